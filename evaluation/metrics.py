"""Per-take metric primitives in NumPy: jitter, errors, lip gap, bilabial closure, agreement.

- :func:`jitter_abs`: mean ABSOLUTE second difference over time (the evaluation's jitter; the
  trainer's :func:`facts.train.validation.jitter` is the mean SQUARED one, used in training
  logs; both exist because they answer different questions: this one is in control units).
- :func:`mae`: mean absolute error between two equal-shaped arrays.
- :class:`LipGap` / :func:`lip_gap_model`: the midline lip gap of a blendshape face as a
  function of rig controls. A blendshape mesh is linear in its weights, so the gap
  ``(upper - lower) . axis`` (before clamping at 0) is exactly ``offset + values @ coef``; the
  coefficients come from the mesh's own lip vertices
  (:attr:`facts.render.blendshape_mesh.BlendshapeMesh.lip_pair`), so for that mesh the
  result equals :meth:`~facts.render.blendshape_mesh.BlendshapeMesh.midline_lip_gap`.
- :func:`closure_stats`: of the frames the audio calls bilabial (p, b, m), how many have the
  lips closed (gap under :data:`CLOSED_GAP`), and of the bilabial spans (runs of such frames),
  how many close at least once.
- :func:`agreement`: frames where two per-frame label sequences agree.
- Content kept without audio, between an input take and its transfer: :func:`pearson`
  (of one control, e.g. ``jawOpen``: :func:`jaw_column` finds it), :func:`mouth_correlation`
  (mean correlation over the mouth controls that move in the input, or in the input and the output) and
  :func:`closures_kept` (input frames with closed lips whose output lips stay closed).

Raises :class:`~facts.toolkit.errors.FactsError` when a mesh cannot drive the rig's controls.
"""

from __future__ import annotations

import re

import numpy as np

from facts.phonemes.visemes import BILABIAL
from facts.render.blendshape_mesh import BlendshapeMesh
from facts.statistics.closure import CLOSED_GAP, LipGapModel
from facts.toolkit.errors import FactsError


def jitter_abs(x: np.ndarray) -> float:
    """Mean absolute second difference over axis 0 of ``x [T, N]`` (0 for T < 3)."""
    x = np.asarray(x, np.float64)
    if x.shape[0] < 3:
        return 0.0
    return float(np.abs(x[2:] - 2.0 * x[1:-1] + x[:-2]).mean())


def mae(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute difference of two arrays of one shape."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"shapes differ: {a.shape} vs {b.shape}")
    return float(np.abs(a - b).mean()) if a.size else 0.0


def lip_gap_model(mesh: BlendshapeMesh, names: tuple[str, ...] | list[str]) -> LipGapModel:
    """The exact linear lip-gap response of ``mesh`` to controls ``names`` (see module doc)."""
    upper, lower, axis = mesh.lip_pair
    match = mesh.match(tuple(names))
    if match.n_matched == 0:
        raise FactsError(f"{mesh.source}: none of the model's controls drives a blendshape of this mesh")
    rest = float((mesh.neutral[upper].astype(np.float64) - mesh.neutral[lower]) @ axis)
    per_target = (mesh.deltas[:, upper].astype(np.float64) - mesh.deltas[:, lower]) @ axis
    coef = np.zeros(len(names), np.float64)
    for k, col in enumerate(match.columns):
        if col >= 0:
            coef[col] = per_target[k]
    return LipGapModel(tuple(names), rest, tuple(float(c) for c in coef), str(mesh.source))


def lip_gap_for(mesh: BlendshapeMesh, names: tuple[str, ...] | list[str]) -> tuple[LipGapModel | None, str]:
    """:func:`lip_gap_model` of ``mesh`` for ``names``, or ``(None, why)`` when the mesh cannot tell the lips'
    gap from these controls (none of them drives it)."""
    if mesh.match(tuple(names)).n_matched == 0:
        return None, f"the face mesh {mesh.source} drives none of these {len(names)} controls (--mesh)"
    gap = lip_gap_model(mesh, names)
    if not any(abs(c) > 1e-9 for c in gap.coef):
        return None, f"none of these controls moves the lips of the face mesh {mesh.source} (--mesh)"
    return gap, ""


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(start, end)`` of each run of True in a 1-D mask."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))


def closure_stats(gap: np.ndarray, audio_visemes: np.ndarray, closed: float = CLOSED_GAP) -> dict[str, int]:
    """Counts for bilabial closure: frames and spans labelled ``p`` by the audio, and closed ones.

    Returns ``{"frames", "closed_frames", "spans", "closed_spans"}``; rates are the ratios.
    """
    bil = np.asarray(audio_visemes) == BILABIAL
    shut = np.asarray(gap) < closed
    spans = _runs(bil)
    return {
        "frames": int(bil.sum()),
        "closed_frames": int((bil & shut).sum()),
        "spans": len(spans),
        "closed_spans": sum(1 for s, e in spans if shut[s:e].any()),
    }


def agreement(a: np.ndarray, b: np.ndarray) -> tuple[int, int]:
    """``(frames equal, frames)`` for two label sequences of one length."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        raise ValueError(f"shapes differ: {a.shape} vs {b.shape}")
    return int((a == b).sum()), int(a.size)


#: A control whose standard deviation over a take is below this does not move in it.
MOVING_SD = 1e-3


def pearson(a: np.ndarray, b: np.ndarray) -> float | None:
    """Pearson correlation of two equal-length series; None when ``a`` does not move.

    An output ``b`` that does not move while ``a`` does correlates 0: the motion was erased.
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"shapes differ: {a.shape} vs {b.shape}")
    if a.size < 2 or a.std() < MOVING_SD:
        return None
    if b.std() < 1e-12:
        return 0.0
    return float(np.clip(np.corrcoef(a, b)[0, 1], -1.0, 1.0))


def jaw_column(names: tuple[str, ...] | list[str]) -> int | None:
    """Index of the jaw-opening control (``jawOpen``, a rig's ``..._jawOpen``, ``jaw_open``), None if absent."""
    for i, name in enumerate(names):
        words = re.split(r"[^0-9a-z]+", re.sub(r"([a-z0-9])([A-Z])", r"\1_\2", name).lower())
        if words[-2:] == ["jaw", "open"]:
            return i
    return None


def mouth_correlation(x: np.ndarray, y: np.ndarray, columns: list[int], still_outputs: bool = True) -> float | None:
    """Mean :func:`pearson` of input ``x`` and output ``y`` (``[T, N]``) over ``columns`` that move in ``x``.

    ``still_outputs=False`` leaves out the columns the output holds still as well (a target style
    whose takes never move a control makes it still: the mouth's motion that is left, read alone).
    """
    # the spread in float64, as pearson reads it: a still float32 column's own std is rounding, not motion
    values = [pearson(x[:, c], y[:, c]) for c in columns
              if still_outputs or np.asarray(y[:, c], np.float64).std() >= 1e-12]
    kept = [v for v in values if v is not None]
    return float(np.mean(kept)) if kept else None


def closures_kept(gap_in: np.ndarray, gap_out: np.ndarray, closed: float = CLOSED_GAP) -> tuple[int, int]:
    """``(frames closed in both, frames closed in the input)`` for two lip-gap series of one length."""
    shut_in, shut_out = np.asarray(gap_in) < closed, np.asarray(gap_out) < closed
    if shut_in.shape != shut_out.shape:
        raise ValueError(f"shapes differ: {shut_in.shape} vs {shut_out.shape}")
    return int((shut_in & shut_out).sum()), int(shut_in.sum())
