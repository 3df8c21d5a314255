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
- content kept without audio, between input and output: correlation of ``jawOpen``, mean
  correlation of the mouth group's moving controls, and lip closures kept (input frames with
  the lips closed on the mesh that stay closed);
- with paired ground truth (:mod:`facts.evaluation.paired`): the mean absolute error to the
  true take in the target style, whole face, mouth, and eyes and brows where the rig has them,
  and the face's by the axis that changed.

The unpaired baselines of :mod:`facts.evaluation.baselines` (the unchanged input, the input
plus the training split's mean style difference, per-control moment matching) are measured
the same way (style accuracy, lip-sync, content, paired error), so the model is always shown
beside them.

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

from .baselines import BASELINES, StyleStats
from .metrics import (
    CLOSED_GAP,
    agreement,
    closure_stats,
    closures_kept,
    jaw_column,
    jitter_abs,
    lip_gap_model,
    mae,
    mouth_correlation,
    pearson,
)
from .paired import Pairs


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


@dataclass
class _Context:
    """What every take's measurement needs: the model, data, classifiers and baselines."""

    model: Any
    store: Any
    axes: list[tuple[str, tuple[str, ...]]]
    sizes: list[int]
    names: tuple[str, ...]
    mouth: list[int]
    jaw: int | None
    gap_model: Any  # a facts.evaluation.metrics.LipGap
    viseme: Any
    style: Any
    pairs: Pairs
    stats: StyleStats | None
    #: Control groups whose paired error is reported beside the face's: the mouth, and the
    #: eyes and brows where the rig has them (their blinks and bursts are events the input
    #: may not predict, so a reader sees where the face's error lies).
    paired_groups: dict[str, list[int]]

    def G(self, x: np.ndarray, idx: np.ndarray) -> np.ndarray:
        from facts.datasets.styles import one_hot

        return self.model.run(x[None], one_hot(idx[None], self.axes))[0]


@dataclass
class _Take:
    """One source take of the split: its table row, values, style, audio visemes and V's visemes."""

    row: int
    x: np.ndarray
    src: np.ndarray
    audio: np.ndarray | None
    vx: np.ndarray | None
    gap: np.ndarray


@dataclass
class _Tables:
    """Per-axis style tables of the model: hits and counts by (source, target), predictions by target."""

    hits: list[np.ndarray]
    count: list[np.ndarray]
    predicted: list[np.ndarray]

    @classmethod
    def empty(cls, sizes: list[int]) -> "_Tables":
        return cls(*([np.zeros((n, n)) for n in sizes] for _ in range(3)))


def _lip_sync(s: _Sums, prefix: str, values: np.ndarray, v_ids: np.ndarray | None, audio: np.ndarray | None,
              gap: np.ndarray) -> None:
    """Viseme-vs-audio agreement and bilabial closure of one take's ``values`` (lip gap ``gap``)."""
    if audio is None:
        return
    if v_ids is not None and len(v_ids):
        s.add(f"{prefix}viseme_audio_agreement", *agreement(v_ids, audio[: len(v_ids)]))
    c = closure_stats(gap, audio)
    s.add(f"{prefix}bilabial_closure", c["closed_frames"], c["frames"])
    s.add(f"{prefix}bilabial_closure_spans", c["closed_spans"], c["spans"])


def _check_fit(model: Any, store: Any, style: Any) -> list[tuple[str, tuple[str, ...]]]:
    """The dataset's style axes, after checking that the model and classifier fit them."""
    names = tuple(store.control_names)
    if tuple(model.controls) != names:
        raise FactsError(f"{model.source}: the model's controls differ from dataset {store.path}'s")
    axes = [(n, tuple(labels)) for n, labels in store.style_axes]
    if [(n, tuple(labels)) for n, labels in model.style_axes] != axes:
        raise FactsError(f"{model.source}: style axes {model.style_axes} differ from dataset {store.path}'s {axes}")
    if style is not None and style.axes != axes:
        raise FactsError(f"{style.path}: style axes {style.axes} differ from dataset {store.path}'s {axes}")
    return axes


def _load_take(ctx: _Context, row: int) -> _Take:
    takes = ctx.store.takes
    lo, n = int(takes.offset[row]), int(takes.length[row])
    x = np.array(ctx.store.frames[lo : lo + n], np.float32)  # a writable copy of the mapped rows
    audio = np.asarray(ctx.store.visemes[lo : lo + n]).argmax(-1) if takes.has_visemes[row] else None
    vx = ctx.viseme.viseme_ids(x) if ctx.viseme is not None else None
    return _Take(row, x, np.asarray(takes.styles[row], np.int64), audio, vx, ctx.gap_model.gap(x))


def _measure_captured(ctx: _Context, s: _Sums, t: _Take, tables: _Tables) -> None:
    """The real take itself (the reference column), and the model sending it to its own style."""
    if ctx.style is not None:
        pred = ctx.style.style_predictions(t.x)
        for a in range(len(ctx.axes)):
            s.add("captured_style_acc", (pred[:, a] == t.src[a]).sum(), len(pred))
            s.add(f"captured_style_acc_{ctx.axes[a][0]}", (pred[:, a] == t.src[a]).sum(), len(pred))
        same = ctx.style.style_predictions(ctx.G(t.x, t.src))
        for a in range(len(ctx.axes)):
            tables.hits[a][t.src[a], t.src[a]] += (same[:, a] == t.src[a]).sum()
            tables.count[a][t.src[a], t.src[a]] += len(same)
    _lip_sync(s, "captured_", t.x, t.vx, t.audio, t.gap)
    s.add("captured_jitter", jitter_abs(t.x) * len(t.x), len(t.x))


def _measure_output(ctx: _Context, s: _Sums, prefix: str, t: _Take, y: np.ndarray, axis: int,
                    tgt: np.ndarray) -> np.ndarray | None:
    """Style, lip-sync and content metrics of one output ``y`` of take ``t``; E's predictions on ``axis``."""
    n = len(t.x)
    pred = None
    if ctx.style is not None:
        pred = ctx.style.style_predictions(y)[:, axis]
        hits = int((pred == tgt[axis]).sum())
        s.add(f"{prefix}style_acc", hits, len(pred))
        s.add(f"{prefix}style_acc_{ctx.axes[axis][0]}", hits, len(pred))
    vy = ctx.viseme.viseme_ids(y) if ctx.viseme is not None else None
    if vy is not None and len(vy):
        s.add(f"{prefix}viseme_agreement", *agreement(vy, t.vx))
    gap = ctx.gap_model.gap(y)
    _lip_sync(s, prefix, y, vy, t.audio, gap)
    s.add(f"{prefix}mouth_error", mae(y[:, ctx.mouth], t.x[:, ctx.mouth]) * n, n)
    s.add(f"{prefix}jitter", jitter_abs(y) * n, n)
    jaw = pearson(t.x[:, ctx.jaw], y[:, ctx.jaw]) if ctx.jaw is not None else None
    if jaw is not None:
        s.add(f"{prefix}jaw_correlation", jaw * n, n)
    mouth = mouth_correlation(t.x, y, ctx.mouth)
    if mouth is not None:
        s.add(f"{prefix}mouth_correlation", mouth * n, n)
    s.add(f"{prefix}closures_kept", *closures_kept(t.gap, gap))
    return pred


def _measure_paired(ctx: _Context, s: _Sums, t: _Take, axis: int, tgt: np.ndarray,
                    outputs: dict[str, np.ndarray]) -> np.ndarray | None:
    """Errors of each output to the true take in style ``tgt`` (None: no ground truth for it)."""
    if not ctx.pairs.available:
        return None
    partner = ctx.pairs.partner(t.row, tgt)
    idx = ctx.pairs.frames(t.row, partner) if partner is not None else None
    if idx is None:
        return None
    plo = int(ctx.store.takes.offset[partner])
    truth = np.asarray(ctx.store.frames[plo + idx], np.float32)
    n = len(t.x)
    for what, pred_v in outputs.items():
        s.add(f"paired_{what}_face", mae(pred_v, truth) * n, n)
        s.add(f"paired_{what}_axis_{ctx.axes[axis][0]}", mae(pred_v, truth) * n, n)
        for group, cols in ctx.paired_groups.items():
            s.add(f"paired_{what}_{group}", mae(pred_v[:, cols], truth[:, cols]) * n, n)
    s.add("paired_pairs", 1, 1)
    return truth


def _measure_transfer(ctx: _Context, s: _Sums, t: _Take, axis: int, tgt: np.ndarray,
                      tables: _Tables) -> tuple[np.ndarray, np.ndarray | None]:
    """The model's transfer of take ``t`` to ``tgt`` and the baselines beside it; (output, truth)."""
    n = len(t.x)
    y = ctx.G(t.x, tgt)
    back = ctx.G(y, t.src)
    pred = _measure_output(ctx, s, "", t, y, axis, tgt)
    if pred is not None:
        tables.hits[axis][t.src[axis], tgt[axis]] += int((pred == tgt[axis]).sum())
        tables.count[axis][t.src[axis], tgt[axis]] += len(pred)
        np.add.at(tables.predicted[axis], (np.full(len(pred), tgt[axis]), pred), 1)
    s.add("cycle_error", mae(back, t.x) * n, n)
    s.add("jitter_source", jitter_abs(t.x) * n, n)
    outputs = {"model": y}
    if ctx.stats is not None:
        for name, out in ctx.stats.outputs(t.x, t.src, tgt).items():
            _measure_output(ctx, s, f"{name}_", t, out, axis, tgt)
            outputs[name] = out
    else:
        outputs["unchanged"] = t.x
    return y, _measure_paired(ctx, s, t, axis, tgt, outputs)


def _output_block(s: _Sums, prefix: str, axes: list, cycle: bool) -> dict[str, Any]:
    """The metrics of one kind of output (the model's, or a baseline's) from the running sums."""
    m = s.mean
    jit, jit_src = m(f"{prefix}jitter"), m("jitter_source")
    return {
        "style_acc": m(f"{prefix}style_acc"),
        "style_acc_per_axis": {name: m(f"{prefix}style_acc_{name}") for name, _ in axes},
        "viseme_agreement": m(f"{prefix}viseme_agreement"),
        "viseme_audio_agreement": m(f"{prefix}viseme_audio_agreement"),
        "bilabial_closure": m(f"{prefix}bilabial_closure"),
        "bilabial_closure_spans": m(f"{prefix}bilabial_closure_spans"),
        "mouth_error": m(f"{prefix}mouth_error"),
        "cycle_error": m("cycle_error") if cycle else None,
        "jitter": jit,
        "jitter_ratio": (jit / jit_src) if jit is not None and jit_src else None,
        "jaw_correlation": m(f"{prefix}jaw_correlation"),
        "mouth_correlation": m(f"{prefix}mouth_correlation"),
        "closures_kept": m(f"{prefix}closures_kept"),
    }


def _captured_block(s: _Sums, axes: list, has_viseme: bool, has_jaw: bool) -> dict[str, Any]:
    m = s.mean
    return {
        "style_acc": m("captured_style_acc"),
        "style_acc_per_axis": {name: m(f"captured_style_acc_{name}") for name, _ in axes},
        "viseme_agreement": 1.0 if has_viseme else None,
        "viseme_audio_agreement": m("captured_viseme_audio_agreement"),
        "bilabial_closure": m("captured_bilabial_closure"),
        "bilabial_closure_spans": m("captured_bilabial_closure_spans"),
        "mouth_error": 0.0,
        "cycle_error": 0.0,
        "jitter": m("captured_jitter"),
        "jitter_ratio": 1.0,
        "jaw_correlation": 1.0 if has_jaw else None,
        "mouth_correlation": 1.0,
        "closures_kept": 1.0 if s.count.get("closures_kept") else None,
    }


def _confusion(tables: _Tables, axes: list) -> dict[str, Any]:
    out = {}
    for a, (name, labels) in enumerate(axes):
        with np.errstate(invalid="ignore", divide="ignore"):
            acc = np.where(tables.count[a] > 0, tables.hits[a] / np.maximum(tables.count[a], 1), np.nan)
        out[name] = {
            "labels": list(labels),
            "transfer_accuracy": [[None if np.isnan(v) else float(v) for v in r] for r in acc],
            "predicted_counts": tables.predicted[a].astype(int).tolist(),
        }
    return out


def _paired_block(s: _Sums, groups: list[str], axes: list) -> dict[str, Any] | None:
    pairs = int(s.total.get("paired_pairs", 0))
    if not pairs:
        return None
    out: dict[str, Any] = {"pairs": pairs}
    for what in ("model", *BASELINES):
        if f"paired_{what}_face" in s.total:
            out[what] = {part: s.mean(f"paired_{what}_{part}") for part in ("face", *groups)}
            # The face's error by the axis that changed (an actor's blinks are another actor's
            # random stream; an emotion of the same actor keeps them).
            out[what]["face_by_axis"] = {name: s.mean(f"paired_{what}_axis_{name}") for name, _ in axes
                                         if f"paired_{what}_axis_{name}" in s.total}
    return out


def _paired_groups(names: tuple[str, ...], mouth: list[int]) -> dict[str, list[int]]:
    from facts.toolkit.rigs import classify_control

    kinds = [classify_control(n) for n in names]
    groups = {"mouth": mouth}
    for group in ("eyes", "brows"):
        cols = [i for i, k in enumerate(kinds) if k == group]
        if cols:
            groups[group] = cols
    return groups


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
    from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
    from facts.toolkit.progress import Progress
    from facts.toolkit.rigs import mouth_indices

    axes = _check_fit(model, store, style)
    names = tuple(store.control_names)
    rows = store.takes.in_split(split)
    if len(rows) == 0:
        raise FactsError(f"{store.path}: the {split} split has no takes")
    if max_takes:
        rows = rows[:max_takes]
    notes = []
    try:
        stats = StyleStats.from_store(store)
    except FactsError as e:
        stats = None
        notes.append(f"no baselines but the unchanged input: {e}")
    gap_model = lip_gap_model(mesh or BlendshapeMesh.load(default_mesh_dir()), names)
    mouth = mouth_indices(store.rig, names)
    ctx = _Context(model, store, axes, [len(labels) for _, labels in axes], names, mouth,
                   jaw_column(names), gap_model, viseme, style, Pairs(store), stats, _paired_groups(names, mouth))
    s = _Sums()
    tables = _Tables.empty(ctx.sizes)
    example: Example | None = None
    per_take: dict[int, Example] = {}
    n_frames = 0
    with Progress(len(rows), "evaluate", "takes") as bar:
        for row in rows:
            t = _load_take(ctx, row)
            n_frames += len(t.x)
            _measure_captured(ctx, s, t, tables)
            for a, tgt in _targets(t.src, ctx.sizes):
                y, truth = _measure_transfer(ctx, s, t, a, tgt, tables)
                candidate = Example(store.takes.take[row], names, store.fps, t.x, y, truth, t.audio,
                                    _style_names(axes, t.src), _style_names(axes, tgt))
                if _better_example(example, truth, axes[a][0]):
                    example = candidate
                if (row in per_take or len(per_take) < EXAMPLE_TAKES) and _better_example(per_take.get(row), truth,
                                                                                           axes[a][0]):
                    per_take[row] = candidate
            bar.update()

    metrics = {
        "model": str(model.source),
        "backend": model.backend,
        "dataset": str(store.path),
        "dataset_fingerprint": store.fingerprint,
        "split": split,
        "takes": int(len(rows)),
        "frames": int(n_frames),
        "transfers": int(sum(len(_targets(np.asarray(store.takes.styles[r]), ctx.sizes)) for r in rows)),
        "viseme_classifier": str(viseme.path) if viseme is not None else None,
        "style_classifier": str(style.path) if style is not None else None,
        "lip_gap": {"mesh": gap_model.source, "closed_below": CLOSED_GAP, "units": "mesh units (m)"},
        "captured": _captured_block(s, axes, viseme is not None, ctx.jaw is not None),
        "transferred": _output_block(s, "", axes, cycle=True),
        "baselines": {b: _output_block(s, f"{b}_", axes, cycle=False) for b in BASELINES if f"{b}_jitter" in s.total},
        "confusion": _confusion(tables, axes) if style is not None else None,
        "paired": _paired_block(s, list(ctx.paired_groups), ctx.axes),
    }
    if viseme is None:
        notes.append("no viseme classifier: viseme agreement left out (give --viseme)")
    if style is None:
        notes.append("no style classifier: style accuracy left out (give --style-classifier)")
    if not ctx.pairs.available:
        notes.append("no paired ground truth in this dataset (pair groups and warps come from facts synth)")
    return Evaluation(metrics, example, notes, list(per_take.values()))
