"""Evaluate a style-transfer model on a dataset split: :func:`evaluate`.

Every take of the split is transferred whole (as ``facts transfer`` does) to every other
label of every style axis, one axis at a time (the others keep the source's labels), and
back to its own style for the cycle. Measured, over all (take, target) pairs:

- style: the independent style classifier E's accuracy on the changed axis (E runs on
  non-overlapping windows of its training length), per axis, with per-axis tables of
  accuracy by (source label, target label) (the diagonal: the take sent to its own style)
  and of predicted against target label;
- lip-sync: V(G(x, s')) against V(x) and against the aligned audio visemes; bilabial closure
  (:func:`facts.evaluation.metrics.closure_stats` on the lip gap of
  :func:`facts.evaluation.metrics.lip_gap_model`); the mouth group's mean absolute change;
- content: cycle error (mean absolute G(G(x, s'), s) - x) and jitter (mean absolute second
  difference) of the transferred takes, and its ratio to the sources';
- with paired ground truth (:mod:`facts.evaluation.paired`): the mean absolute error to the
  true take in the target style, whole face and mouth, and the same for the two baselines
  (the unchanged input; the input plus the training split's mean style difference).

The real takes themselves are measured the same way as the ``captured`` reference. All
errors are in the rig's raw units (ARKit: 0..1). Returns an :class:`Evaluation` (metrics as
plain data plus one example take for the report's pictures). Raises
:class:`~facts.toolkit.errors.FactsError` for a model and dataset that do not fit together.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from facts.toolkit.errors import FactsError

from .metrics import CLOSED_GAP, agreement, closure_stats, jitter_abs, lip_gap_model, mae
from .paired import MeanShift, Pairs


@dataclass
class Example:
    """One take and its transfer, kept for plots and the face preview."""

    take: str
    names: tuple[str, ...]
    fps: float
    source: np.ndarray
    transferred: np.ndarray
    truth: np.ndarray | None
    audio_visemes: np.ndarray | None
    source_style: dict[str, str]
    target_style: dict[str, str]


#: How many takes keep an example each for the report's videos (the first of the split).
EXAMPLE_TAKES = 2


@dataclass
class Evaluation:
    """What :func:`evaluate` measured (``metrics``: JSON-ready), an example take and one per take for videos."""

    metrics: dict[str, Any]
    example: Example | None = None
    notes: list[str] = field(default_factory=list)
    examples: list[Example] = field(default_factory=list)


class _Sums:
    """Running totals and counts per name."""

    def __init__(self) -> None:
        self.total: dict[str, float] = {}
        self.count: dict[str, float] = {}

    def add(self, name: str, total: float, count: float) -> None:
        self.total[name] = self.total.get(name, 0.0) + float(total)
        self.count[name] = self.count.get(name, 0.0) + float(count)

    def mean(self, name: str) -> float | None:
        c = self.count.get(name, 0.0)
        return self.total[name] / c if c > 0 else None


def _targets(source: np.ndarray, sizes: list[int]) -> list[tuple[int, np.ndarray]]:
    """(changed axis, target labels) for every other label of every axis."""
    out = []
    for a, n in enumerate(sizes):
        for j in range(n):
            if j != source[a]:
                t = source.copy()
                t[a] = j
                out.append((a, t))
    return out


def _better_example(current: Example | None, truth: np.ndarray | None, axis: str) -> bool:
    """Whether a transfer on ``axis`` makes a better example: one with ground truth, on emotion if any."""
    if current is None:
        return True
    changed = [k for k, v in current.target_style.items() if current.source_style[k] != v]
    score = lambda has_truth, on_emotion: 2 * has_truth + on_emotion  # noqa: E731
    return score(truth is not None, axis == "emotion") > score(current.truth is not None, changed == ["emotion"])


def _style_names(axes: list, idx: np.ndarray) -> dict[str, str]:
    return {name: labels[int(i)] for (name, labels), i in zip(axes, idx)}


def _lip_sync(s: _Sums, prefix: str, values: np.ndarray, v_ids: np.ndarray | None, audio: np.ndarray | None,
              gap_model) -> None:  # noqa: ANN001 - a facts.evaluation.metrics.LipGap
    """Viseme-vs-audio agreement and bilabial closure of one take's ``values``."""
    if audio is None:
        return
    if v_ids is not None and len(v_ids):
        s.add(f"{prefix}viseme_audio_agreement", *agreement(v_ids, audio[: len(v_ids)]))
    c = closure_stats(gap_model.gap(values), audio)
    s.add(f"{prefix}bilabial_closure", c["closed_frames"], c["frames"])
    s.add(f"{prefix}bilabial_closure_spans", c["closed_spans"], c["spans"])


def evaluate(
    model: Any,
    store: Any,
    split: str = "val",
    viseme: Any = None,
    style: Any = None,
    mesh: Any = None,
    max_takes: int | None = None,
) -> Evaluation:
    """Measure ``model`` (a :class:`~facts.export.backends.Generator`) on ``store``'s ``split``.

    ``viseme`` / ``style`` are :class:`~facts.evaluation.models.Classifier` (or None: those
    metrics are left out); ``mesh`` a :class:`~facts.render.blendshape_mesh.BlendshapeMesh`
    for the lip gap (default: the bundled ARKit face); ``max_takes`` caps the takes measured.
    """
    from facts.datasets.styles import one_hot
    from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
    from facts.toolkit.progress import Progress
    from facts.toolkit.rigs import mouth_indices

    names = tuple(store.control_names)
    if tuple(model.controls) != names:
        raise FactsError(f"{model.source}: the model's controls differ from dataset {store.path}'s")
    axes = [(n, tuple(labels)) for n, labels in store.style_axes]
    if [(n, tuple(labels)) for n, labels in model.style_axes] != axes:
        raise FactsError(f"{model.source}: style axes {model.style_axes} differ from dataset {store.path}'s {axes}")
    if style is not None and style.axes != axes:
        raise FactsError(f"{style.path}: style axes {style.axes} differ from dataset {store.path}'s {axes}")
    sizes = [len(labels) for _, labels in axes]
    mesh = mesh or BlendshapeMesh.load(default_mesh_dir())
    gap_model = lip_gap_model(mesh, names)
    mouth = mouth_indices(store.rig, names)
    takes = store.takes
    rows = takes.in_split(split)
    if len(rows) == 0:
        raise FactsError(f"{store.path}: the {split} split has no takes")
    if max_takes:
        rows = rows[:max_takes]
    pairs = Pairs(store)
    shift = MeanShift(store)
    s = _Sums()
    transfer_hits = [np.zeros((n, n)) for n in sizes]
    transfer_count = [np.zeros((n, n)) for n in sizes]
    predicted = [np.zeros((n, n)) for n in sizes]
    example: Example | None = None
    per_take: dict[int, Example] = {}
    n_pairs = n_frames = 0

    def G(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
        return model.run(x[None], one_hot(idx[None], axes))[0]

    with Progress(len(rows), "evaluate", "takes") as bar:
        for row in rows:
            lo, n = int(takes.offset[row]), int(takes.length[row])
            x = np.array(store.frames[lo : lo + n], np.float32)  # a writable copy of the mapped rows
            src = np.asarray(takes.styles[row], np.int64)
            audio = np.asarray(store.visemes[lo : lo + n]).argmax(-1) if takes.has_visemes[row] else None
            n_frames += n
            vx = viseme.viseme_ids(x) if viseme is not None else None
            # the captured data itself: the reference row
            if style is not None:
                pred = style.style_predictions(x)
                for a in range(len(axes)):
                    s.add("captured_style_acc", (pred[:, a] == src[a]).sum(), len(pred))
                    s.add(f"captured_style_acc_{axes[a][0]}", (pred[:, a] == src[a]).sum(), len(pred))
                same = style.style_predictions(G(x, src))
                for a in range(len(axes)):
                    transfer_hits[a][src[a], src[a]] += (same[:, a] == src[a]).sum()
                    transfer_count[a][src[a], src[a]] += len(same)
            _lip_sync(s, "captured_", x, vx, audio, gap_model)
            s.add("captured_jitter", jitter_abs(x) * n, n)
            for a, tgt in _targets(src, sizes):
                y = G(x, tgt)
                back = G(y, src)
                if style is not None:
                    pred = style.style_predictions(y)[:, a]
                    hits = int((pred == tgt[a]).sum())
                    s.add("style_acc", hits, len(pred))
                    s.add(f"style_acc_{axes[a][0]}", hits, len(pred))
                    transfer_hits[a][src[a], tgt[a]] += hits
                    transfer_count[a][src[a], tgt[a]] += len(pred)
                    np.add.at(predicted[a], (np.full(len(pred), tgt[a]), pred), 1)
                vy = viseme.viseme_ids(y) if viseme is not None else None
                if vy is not None and len(vy):
                    s.add("viseme_agreement", *agreement(vy, vx))
                _lip_sync(s, "", y, vy, audio, gap_model)
                s.add("mouth_error", mae(y[:, mouth], x[:, mouth]) * n, n)
                s.add("cycle_error", mae(back, x) * n, n)
                s.add("jitter", jitter_abs(y) * n, n)
                s.add("jitter_source", jitter_abs(x) * n, n)
                partner = pairs.partner(row, tgt) if pairs.available else None
                idx = pairs.frames(row, partner) if partner is not None else None
                truth = None
                if idx is not None:
                    plo = int(takes.offset[partner])
                    truth = np.asarray(store.frames[plo + idx], np.float32)
                    n_pairs += 1
                    delta = shift.shift(src, tgt)
                    for what, pred_v in (("model", y), ("unchanged", x), ("mean_shift", None if delta is None else x + delta)):
                        if pred_v is None:
                            continue
                        s.add(f"paired_{what}_face", mae(pred_v, truth) * n, n)
                        s.add(f"paired_{what}_mouth", mae(pred_v[:, mouth], truth[:, mouth]) * n, n)
                candidate = Example(takes.take[row], names, store.fps, x, y, truth, audio,
                                    _style_names(axes, src), _style_names(axes, tgt))
                if _better_example(example, truth, axes[a][0]):
                    example = candidate
                if (row in per_take or len(per_take) < EXAMPLE_TAKES) and _better_example(per_take.get(row), truth,
                                                                                           axes[a][0]):
                    per_take[row] = candidate
            bar.update()

    def m(name: str) -> float | None:
        return s.mean(name)

    jit, jit_src = m("jitter"), m("jitter_source")
    transferred = {
        "style_acc": m("style_acc"),
        "style_acc_per_axis": {name: m(f"style_acc_{name}") for name, _ in axes},
        "viseme_agreement": m("viseme_agreement"),
        "viseme_audio_agreement": m("viseme_audio_agreement"),
        "bilabial_closure": m("bilabial_closure"),
        "bilabial_closure_spans": m("bilabial_closure_spans"),
        "mouth_error": m("mouth_error"),
        "cycle_error": m("cycle_error"),
        "jitter": jit,
        "jitter_ratio": (jit / jit_src) if jit is not None and jit_src else None,
    }
    captured = {
        "style_acc": m("captured_style_acc"),
        "style_acc_per_axis": {name: m(f"captured_style_acc_{name}") for name, _ in axes},
        "viseme_agreement": 1.0 if viseme is not None else None,
        "viseme_audio_agreement": m("captured_viseme_audio_agreement"),
        "bilabial_closure": m("captured_bilabial_closure"),
        "bilabial_closure_spans": m("captured_bilabial_closure_spans"),
        "mouth_error": 0.0,
        "cycle_error": 0.0,
        "jitter": m("captured_jitter"),
        "jitter_ratio": 1.0,
    }
    confusion = {}
    for a, (name, labels) in enumerate(axes):
        with np.errstate(invalid="ignore", divide="ignore"):
            acc = np.where(transfer_count[a] > 0, transfer_hits[a] / np.maximum(transfer_count[a], 1), np.nan)
        confusion[name] = {
            "labels": list(labels),
            "transfer_accuracy": [[None if np.isnan(v) else float(v) for v in r] for r in acc],
            "predicted_counts": predicted[a].astype(int).tolist(),
        }
    paired = None
    if n_pairs:
        paired = {"pairs": n_pairs}
        for what in ("model", "unchanged", "mean_shift"):
            paired[what] = {"face": m(f"paired_{what}_face"), "mouth": m(f"paired_{what}_mouth")}
    metrics = {
        "model": str(model.source),
        "backend": model.backend,
        "dataset": str(store.path),
        "dataset_fingerprint": store.fingerprint,
        "split": split,
        "takes": int(len(rows)),
        "frames": int(n_frames),
        "transfers": int(sum(len(_targets(np.asarray(takes.styles[r]), sizes)) for r in rows)),
        "viseme_classifier": str(viseme.path) if viseme is not None else None,
        "style_classifier": str(style.path) if style is not None else None,
        "lip_gap": {"mesh": gap_model.source, "closed_below": CLOSED_GAP, "units": "mesh units (m)"},
        "captured": captured,
        "transferred": transferred,
        "confusion": confusion if style is not None else None,
        "paired": paired,
    }
    notes = []
    if viseme is None:
        notes.append("no viseme classifier: viseme agreement left out (give --viseme)")
    if style is None:
        notes.append("no style classifier: style accuracy left out (give --style-classifier)")
    if not pairs.available:
        notes.append("no paired ground truth in this dataset (pair groups and warps come from facts synth)")
    return Evaluation(metrics, example, notes, list(per_take.values()))
