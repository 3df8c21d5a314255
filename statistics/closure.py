"""Closed lips stay closed: a transfer's output blended back toward its input where the input's lips meet.

A bilabial closure (p, b, m) or a resting closed mouth is what a viewer checks first, and a style
that holds the mouth open (a fearful face) would open every one of them. On a blendshape face the
midline lip gap is linear in the rig's weights, ``offset + values @ coef`` (exact for the mesh;
:func:`facts.evaluation.metrics.lip_gap_model` computes it from a face mesh). This module holds that
model as plain numbers (:class:`LipGapModel`) so that everything below the renderer can use it.

:func:`keep_closures` takes input and output frames (torch tensors ``[..., T, N]``, or NumPy
arrays): for each frame whose input gap is under ``closed`` (the evaluation's threshold,
:data:`CLOSED_GAP`: 3 mm on the bundled ARKit face) and whose output gap is over ``margin *
closed``, it blends the output's lip-gap controls (those with a non-zero coefficient) toward the
input's by the smallest share that brings the gap down to ``margin * closed``; the gap being
linear, that share is exact. Input frames just open (within ``band``, :data:`BAND`, over the
threshold) get a ceiling that rises from ``margin * closed`` to no limit across the band, so the
output is a continuous function of the input: a hard threshold would let float32 and float64 (an
ONNX export and its checkpoint) disagree by a whole correction on a frame that sits on it; for
the same reason the share fades to 0 where the output's gap is within :data:`ROOM` of the
input's (so a closed frame may end up to ``ROOM / 4`` over its input's gap). The share is then
spread to the neighbouring frames (a maximum weighted by a Gaussian of ``spread`` frames), so
the correction fades in and out instead of stepping. Frames whose input lips are open are left
alone: the style may open or close them. The same function runs in
``facts transfer --method``, in the evaluation's baselines and inside a generator's ONNX graph.

With ``take_quantile`` (``q`` in (0, 1]) the share is one number for the whole take instead: the
``q``-quantile (nearest rank) of the shares its closed frames need, so at least ``q`` of them come
out closed. A share that varies from frame to frame mixes the input's mouth and the transfer's,
which a control's correlation with the input reads as lost motion; one share for the take keeps
each lip-gap control an affine function of the input and its transfer. With ``blend`` only some
lip-gap controls are blended back (the speech controls, say: the jaw and the lips' opening), and
the others (a smile, a frown) keep the transfer's values; the share then closes what gap they
leave as well, where the blended controls can. :class:`ClosureKeeping` names one such choice (the
quantile and the blended controls) so that a generator's way can be kept again outside it (a
transfer run relative to a performer's reference take); :meth:`ClosureKeeping.on_speech` is the
real-takes recipe's way (:data:`SPEECH_QUANTILE` on the speech controls), which ``facts transfer
--method ... --closures take`` gives the statistics too.

Raises :class:`~facts.toolkit.errors.FactsError` for a model whose controls do not match, and
:class:`~facts.toolkit.errors.FormatError` for a damaged one in a file.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from facts.toolkit.errors import FactsError, FormatError

#: Lips closer than this are closed (mesh units: metres for the bundled ARKit face).
CLOSED_GAP = 0.003
#: Closed input frames are brought to this share of :data:`CLOSED_GAP` (a margin under the threshold).
MARGIN = 0.8
#: Over this much input gap above :data:`CLOSED_GAP` the corrections fade out (mesh units).
BAND = 0.001
#: Output gaps within this much of the input's are blended in proportion (mesh units): see :func:`closure_share`.
ROOM = 1e-4
#: The Gaussian width, in frames at 60 fps, over which a correction fades in and out.
SPREAD = 3.0
#: :meth:`ClosureKeeping.on_speech`'s take quantile: 90% of a take's closed frames come out closed.
SPEECH_QUANTILE = 0.9


@dataclass(frozen=True)
class LipGapModel:
    """The midline lip gap ``offset + values @ coef`` of a face (mesh units) for controls ``names``."""

    names: tuple[str, ...]
    offset: float
    coef: tuple[float, ...]
    source: str

    @property
    def coefficients(self) -> np.ndarray:
        """``coef`` as float64 ``[N]``."""
        return np.asarray(self.coef, np.float64)

    def gap(self, values: np.ndarray) -> np.ndarray:
        """The gap per frame of ``values [..., len(names)]`` (0 where the lips would pass each other)."""
        return np.maximum(self.offset + np.asarray(values, np.float64) @ self.coefficients, 0.0)

    def for_controls(self, controls: Sequence[str]) -> np.ndarray:
        """``coef`` as float64 ``[N]`` for ``controls``, which must be this model's; a one-line error if not."""
        if tuple(controls) != self.names:
            raise FactsError(f"{self.source}: a lip-gap model for other controls ({len(self.names)}) than the "
                             f"data's ({len(controls)})")
        return np.asarray(self.coef, np.float64)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {"names": list(self.names), "offset": self.offset, "coef": list(self.coef), "source": self.source}

    @classmethod
    def from_json(cls, d: Mapping[str, Any], where: str) -> LipGapModel:
        """Rebuild from :meth:`to_json` output; :class:`FormatError` naming ``where`` if it does not fit."""
        try:
            names, coef = tuple(str(n) for n in d["names"]), tuple(float(c) for c in d["coef"])
            offset = float(d["offset"])
        except (KeyError, TypeError, ValueError):
            raise FormatError(where, "lip_gap must hold names, offset and coef") from None
        if len(names) != len(coef) or not all(math.isfinite(v) for v in (offset, *coef)):
            raise FormatError(where, "lip_gap: names and coef differ in length, or a value is not finite")
        return cls(names, offset, coef, str(d.get("source", where)))


@dataclass(frozen=True)
class ClosureKeeping:
    """How closed lips are kept closed: :func:`keep_closures`' ``take_quantile`` and the controls it
    blends back (``blend``). :meth:`apply` runs it; ``None`` where a caller takes one stands for the
    default, a share per frame over every lip-gap control."""

    take_quantile: float
    controls: tuple[str, ...]

    @classmethod
    def from_json(cls, d: Mapping[str, Any] | None) -> ClosureKeeping | None:
        """From a model card's checked ``closures`` field (``{"take_quantile", "controls"}``; None stays None)."""
        return None if d is None else cls(float(d["take_quantile"]), tuple(str(c) for c in d["controls"]))

    @classmethod
    def per_frame(cls, controls: Sequence[str]) -> ClosureKeeping:
        """The default: a share per frame over every lip-gap control among ``controls``, every closed frame kept."""
        return cls(0.0, tuple(controls))

    @classmethod
    def on_speech(cls, rig: str, controls: Sequence[str], take_quantile: float = SPEECH_QUANTILE) -> ClosureKeeping:
        """One share per take (``take_quantile`` of the shares its closed frames need) on the rig's
        ``speech`` controls (jaw, tongue and the lips' opening, funnel, pucker and roll), the way the
        real-takes recipe's generator keeps them: the smile, frown, press and stretch keep the
        transfer's values and each speech control stays an affine function of the input and the
        transfer. A rig without speech controls blends every lip-gap control."""
        from facts.toolkit.rigs import profile_of

        speech = set(profile_of(rig, controls).groups.get("speech", ()))
        chosen = tuple(c for c in controls if c in speech) or tuple(controls)
        return cls(float(take_quantile), chosen)

    def blend(self, names: Sequence[str]) -> np.ndarray:
        """The :func:`keep_closures` ``blend`` mask ``[N]`` of ``names``: True on :attr:`controls`."""
        chosen = set(self.controls)
        return np.array([n in chosen for n in names], bool)

    def apply(self, x: np.ndarray, y: np.ndarray, gap: LipGapModel, controls: Sequence[str], fps: float) -> np.ndarray:
        """:func:`keep_closures` of frames ``y`` toward ``x`` (``[T, N]`` of ``controls``, ``gap``'s) this way."""
        return keep_closures(x, y, gap.for_controls(controls), gap.offset, fps=fps, take_quantile=self.take_quantile,
                             blend=self.blend(controls))


def spread_weights(spread: float, fps: float = 60.0) -> torch.Tensor:
    """The Gaussian weights ``[2r + 1]`` (centre 1) of a spread of ``spread`` frames at 60 fps, scaled to ``fps``."""
    sigma = spread * fps / 60.0
    r = int(math.ceil(3 * sigma))
    k = torch.arange(-r, r + 1, dtype=torch.float64)
    return torch.exp(-0.5 * (k / max(sigma, 1e-9)) ** 2) if r else torch.ones(1, dtype=torch.float64)


def _envelope(share: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``max_k share[t + k] * w[k]`` along the last axis; zeros beyond the ends."""
    r = (len(weights) - 1) // 2
    if r == 0:
        return share
    padded = torch.nn.functional.pad(share, (r, r))
    out = share
    for i, w in enumerate(weights.tolist()):
        k = i - r
        if k == 0:
            continue
        # slice ends counted from the end, not from a length: a traced ONNX graph then holds for any length
        out = torch.maximum(out, padded[..., r + k : (k - r) or None] * w)
    return out


def closure_share(
    gap_in: torch.Tensor, room: torch.Tensor, closed: float = CLOSED_GAP, margin: float = MARGIN, band: float = BAND,
    rest: torch.Tensor | float = 0.0,
) -> torch.Tensor:
    """Per frame, the share of the way back to the input that closes the output's lips (0 where nothing is needed).

    ``room`` is how much more open the blended controls leave the output's lips than the input's
    (taken from the controls' difference so that two rounded gaps do not cancel), ``rest`` what
    the controls that are not blended add to the gap (0 when every lip-gap control is). The
    output's gap may reach ``margin * closed`` where the input's is under ``closed``, and
    ``margin * closed / (1 - u)`` where it is ``u`` of the way across the ``band`` above it; where
    ``rest`` alone passes that, the share is 1.
    """
    u = ((gap_in - closed) / max(band, 1e-12)).clamp(0.0, 1.0)
    ceiling = margin * closed / (1.0 - u).clamp_min(1e-6)
    excess = gap_in + rest + room - ceiling
    need = (u < 1.0) & (excess > 0) & (room > 0)
    share = torch.where(need, excess / torch.where(need, room, torch.ones_like(room)), torch.zeros_like(room))
    # Where the output's lips are barely more open than the input's the blend fades to nothing, so a
    # share that jumps to 1 there (the input's own gap above the ceiling) moves no frame, nor its neighbours.
    return share.clamp(0.0, 1.0) * (room / ROOM).clamp(0.0, 1.0)


def take_share(share: torch.Tensor, closed: torch.Tensor, quantile: float) -> torch.Tensor:
    """Per take, the ``quantile`` (nearest rank) of ``share [..., T]`` over the frames where ``closed``
    (0 for a take with none), broadcast back to ``[..., T]``; exportable to ONNX (a sort and a gather)."""
    if share.shape[-1] == 0:
        return share
    ranked, _ = torch.sort(torch.where(closed, share, torch.full_like(share, -1.0)), dim=-1)
    # the rank in float64: in float32 0.3 * 50 is a hair over 15, and the ceiling would take the 16th
    n_closed = closed.to(torch.float64).sum(-1, keepdim=True)
    n_open = share.shape[-1] - n_closed
    rank = n_open + torch.clamp(torch.ceil(quantile * n_closed) - 1.0, min=0.0)
    rank = torch.minimum(rank, torch.full_like(rank, share.shape[-1] - 1))
    # with no closed frame the rank lands on an open one's -1, which the clamp makes 0
    return torch.gather(ranked, -1, rank.to(torch.int64)).clamp_min(0.0).expand_as(share)


def keep_closures(
    x: Any,
    y: Any,
    coef: Any,
    offset: float,
    closed: float = CLOSED_GAP,
    margin: float = MARGIN,
    spread: float = SPREAD,
    fps: float = 60.0,
    take_quantile: float = 0.0,
    blend: Any = None,
) -> Any:
    """``y`` with the lips closed wherever ``x``'s are (see the module doc); same type and shape as ``y``.

    ``x`` and ``y`` are ``[..., T, N]`` (torch or NumPy), ``coef`` the lip-gap coefficients ``[N]``;
    ``take_quantile`` in (0, 1] gives one share per take (module doc), 0 a share per frame.
    ``blend`` (a boolean mask ``[N]``; None: every control) limits the blend to those lip-gap
    controls: the others keep the output's values, and the share closes the gap they leave too
    where it can. A torch output keeps ``y``'s gradient (the share itself is computed without one).
    """
    if not 0.0 <= take_quantile <= 1.0:
        raise FactsError(f"keep_closures: take_quantile must be in [0, 1], got {take_quantile}")
    as_numpy = isinstance(y, np.ndarray)
    xt = torch.as_tensor(np.asarray(x, np.float64) if as_numpy else x)
    yt = torch.as_tensor(np.asarray(y, np.float64) if as_numpy else y)
    c = torch.as_tensor(np.asarray(coef, np.float64) if not torch.is_tensor(coef) else coef).to(yt.dtype)
    if c.shape[-1] != yt.shape[-1] or xt.shape != yt.shape:
        raise FactsError(f"keep_closures: input {tuple(xt.shape)}, output {tuple(yt.shape)} and "
                         f"{c.shape[-1]} coefficients do not fit together")
    mask = (c != 0).to(yt.dtype)
    if blend is not None:
        chosen = torch.as_tensor(np.asarray(blend, bool) if not torch.is_tensor(blend) else blend)
        if chosen.shape != c.shape:
            raise FactsError(f"keep_closures: a blend mask of {tuple(chosen.shape)} for {c.shape[-1]} controls")
        mask = mask * chosen.to(yt.dtype)
    with torch.no_grad():
        gx = offset + xt.to(yt.dtype) @ c
        change = yt - xt.to(yt.dtype)
        room = change @ (c * mask)
        need = closure_share(gx, room, closed, margin, rest=change @ (c * (1.0 - mask)))
        if take_quantile > 0:
            share = take_share(need, gx < closed, take_quantile)
        else:
            share = _envelope(need, spread_weights(spread, fps).to(yt.dtype))
    out = yt + (share[..., None] * mask) * (xt.to(yt.dtype) - yt)
    return out.numpy().astype(np.asarray(y).dtype) if as_numpy else out
