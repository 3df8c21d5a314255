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
  difference) of the transferred takes, and its ratio to the sources': pooled over every frame
  (which the takes that move most weigh most) and the mean of each transfer's own ratio;
- content kept without audio, between input and output: correlation of ``jawOpen``, mean
  correlation of the mouth group's moving controls, and lip closures kept (input frames with
  the lips closed on the mesh that stay closed);
- with paired ground truth (:mod:`facts.evaluation.paired`): the mean absolute error to the
  true take in the target style, whole face, mouth, and eyes and brows where the rig has them,
  and the face's by the axis that changed.

The unpaired baselines of :mod:`facts.evaluation.baselines` (the unchanged input and the
statistical methods as ``facts transfer --method`` runs them: the mean shift, moment matching
and spectral matching) are measured the same way (style accuracy, lip-sync, content, paired
error), so the model is always shown beside them. Every output is judged by E (at take level)
and by the statistical judges of :mod:`facts.evaluation.judging`; the verdict
(:mod:`facts.evaluation.verdict`) sets the model against each statistic.

The real takes themselves are measured the same way as the ``captured`` reference. All
errors are in the rig's raw units (ARKit: 0..1). Returns an :class:`Evaluation` (metrics as
plain data plus one example take for the report's pictures). Raises
:class:`~facts.toolkit.errors.FactsError` for a model and dataset that do not fit together.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from facts.statistics.performer import Performer
from facts.toolkit.errors import FactsError, FormatError

from .baselines import BASELINES, StyleStats
from .judging import SplitJudges, take_label
from .metrics import (
    CLOSED_GAP,
    agreement,
    closure_stats,
    closures_kept,
    jaw_column,
    jitter_abs,
    lip_gap_for,
    mae,
    mouth_correlation,
    pearson,
)
from .paired import Pairs
from .verdict import verdict

#: The judges of style, E first: the project's own classifier, then the statistical families.
JUDGES: tuple[str, ...] = ("E", "levels", "dynamics", "spectrum")


@dataclass(frozen=True)
class HeldOutTake:
    """A take from outside the dataset to measure: its name, raw values (the dataset's controls, at its
    rate) and style label indices."""

    name: str
    values: np.ndarray
    style: np.ndarray
    performer: str | None = None
    """Who performs it (the manifest's performer column), None if it has none."""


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
    gap_model: Any  # a facts.statistics.closure.LipGapModel, or None when the mesh cannot tell the lips' gap
    viseme: Any
    style: Any
    pairs: Pairs
    stats: StyleStats | None
    judges: SplitJudges | None
    #: Control groups whose paired error is reported beside the face's: the mouth, and the
    #: eyes and brows where the rig has them (their blinks and bursts are events the input
    #: may not predict, so a reader sees where the face's error lies).
    paired_groups: dict[str, list[int]]
    #: With a reference take: the performer every measured take is of (the model and the statistics
    #: run relative to their face).
    performer: Performer | None = None

    def G(self, x: np.ndarray, source: np.ndarray, target: np.ndarray) -> np.ndarray:
        """The model's transfer of ``x`` (in style ``source``) to ``target`` (label indices)."""
        from facts.datasets.styles import one_hot
        from facts.export.transfer import on_performer_run

        code = one_hot(target[None], self.axes)
        if getattr(self.model, "needs_source", False):
            code = np.concatenate([one_hot(source[None], self.axes), code], axis=-1)
        if self.performer is not None:
            run = on_performer_run(self.model, code[0], self.performer, _style_names(self.axes, source),
                                   _style_names(self.axes, target))
            return run(np.asarray(x, np.float32))
        return self.model.run(x[None], code)[0]


@dataclass
class _Take:
    """One source take: its table row (None: a take from outside the dataset), values, style, audio
    visemes and V's visemes."""

    row: int | None
    x: np.ndarray
    src: np.ndarray
    audio: np.ndarray | None
    vx: np.ndarray | None
    gap: np.ndarray | None
    jitter: float
    """:func:`~facts.evaluation.metrics.jitter_abs` of ``x``, which every output's ratio is to."""
    name: str = ""
    performer: str | None = None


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
              gap: np.ndarray | None) -> None:
    """Viseme-vs-audio agreement and bilabial closure of one take's ``values`` (lip gap ``gap``; None: no closure)."""
    if audio is None:
        return
    if v_ids is not None and len(v_ids):
        s.add(f"{prefix}viseme_audio_agreement", *agreement(v_ids, audio[: len(v_ids)]))
    if gap is None:
        return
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
    return _Take(row, x, np.asarray(takes.styles[row], np.int64), audio, vx, _gap(ctx, x), jitter_abs(x),
                 takes.take[row], takes.performer_of(row))


def _held_out_take(ctx: _Context, take: HeldOutTake) -> _Take:
    """A take from outside the dataset (no audio visemes, no ground truth)."""
    x = np.asarray(take.values, np.float32)
    vx = ctx.viseme.viseme_ids(x) if ctx.viseme is not None else None
    return _Take(None, x, np.asarray(take.style, np.int64), None, vx, _gap(ctx, x), jitter_abs(x), take.name,
                 take.performer)


def _gap(ctx: _Context, values: np.ndarray) -> np.ndarray | None:
    """The lip gap per frame of ``values``; None when the face mesh cannot tell it from these controls."""
    return None if ctx.gap_model is None else ctx.gap_model.gap(values)


def _judge(ctx: _Context, s: _Sums, prefix: str, y: np.ndarray, axis: int, t: _Take, goal: int,
           e_windows: np.ndarray | None) -> None:
    """Whether each judge (E at take level, and the statistical ones) names label ``goal`` on ``axis`` for ``y``,
    an output of take ``t`` (whose style and performer the judges read it relative to)."""
    if e_windows is not None:
        label = take_label(e_windows)
        if label is not None:
            s.add(f"{prefix}judged_E", label == goal, 1)
            s.add(f"{prefix}judged_E_{ctx.axes[axis][0]}", label == goal, 1)
    if ctx.judges is not None:
        for family, label in ctx.judges.judge(y, axis, t.src, t.performer).items():
            s.add(f"{prefix}judged_{family}", label == goal, 1)
            s.add(f"{prefix}judged_{family}_{ctx.axes[axis][0]}", label == goal, 1)


def _measure_captured(ctx: _Context, s: _Sums, t: _Take, tables: _Tables) -> None:
    """The real take itself (the reference column), and the model sending it to its own style."""
    pred = None
    if ctx.style is not None:
        pred = ctx.style.style_predictions(t.x)
        for a in range(len(ctx.axes)):
            s.add("captured_style_acc", (pred[:, a] == t.src[a]).sum(), len(pred))
            s.add(f"captured_style_acc_{ctx.axes[a][0]}", (pred[:, a] == t.src[a]).sum(), len(pred))
        same = ctx.style.style_predictions(ctx.G(t.x, t.src, t.src))
        for a in range(len(ctx.axes)):
            tables.hits[a][t.src[a], t.src[a]] += (same[:, a] == t.src[a]).sum()
            tables.count[a][t.src[a], t.src[a]] += len(same)
    for a in range(len(ctx.axes)):
        _judge(ctx, s, "captured_", t.x, a, t, int(t.src[a]), None if pred is None else pred[:, a])
    _lip_sync(s, "captured_", t.x, t.vx, t.audio, t.gap)
    s.add("captured_jitter", t.jitter * len(t.x), len(t.x))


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
    _judge(ctx, s, prefix, y, axis, t, int(tgt[axis]), pred)
    vy = ctx.viseme.viseme_ids(y) if ctx.viseme is not None else None
    if vy is not None and len(vy):
        s.add(f"{prefix}viseme_agreement", *agreement(vy, t.vx))
    gap = _gap(ctx, y)
    _lip_sync(s, prefix, y, vy, t.audio, gap)
    s.add(f"{prefix}mouth_error", mae(y[:, ctx.mouth], t.x[:, ctx.mouth]) * n, n)
    jit = jitter_abs(y)
    s.add(f"{prefix}jitter", jit * n, n)
    if t.jitter > 0:
        s.add(f"{prefix}jitter_ratio_per_transfer", jit / t.jitter, 1)
    jaw = pearson(t.x[:, ctx.jaw], y[:, ctx.jaw]) if ctx.jaw is not None else None
    if jaw is not None:
        s.add(f"{prefix}jaw_correlation", jaw * n, n)
    mouth = mouth_correlation(t.x, y, ctx.mouth)
    if mouth is not None:
        s.add(f"{prefix}mouth_correlation", mouth * n, n)
    moving = mouth_correlation(t.x, y, ctx.mouth, still_outputs=False)
    if moving is not None:
        s.add(f"{prefix}mouth_correlation_moving", moving * n, n)
    if gap is not None:
        s.add(f"{prefix}closures_kept", *closures_kept(t.gap, gap))
    return pred


def _measure_paired(ctx: _Context, s: _Sums, t: _Take, axis: int, tgt: np.ndarray,
                    outputs: dict[str, np.ndarray]) -> np.ndarray | None:
    """Errors of each output to the true take in style ``tgt`` (None: no ground truth for it)."""
    if not ctx.pairs.available or t.row is None:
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
    y = ctx.G(t.x, t.src, tgt)
    back = ctx.G(y, tgt, t.src)
    pred = _measure_output(ctx, s, "", t, y, axis, tgt)
    if pred is not None:
        tables.hits[axis][t.src[axis], tgt[axis]] += int((pred == tgt[axis]).sum())
        tables.count[axis][t.src[axis], tgt[axis]] += len(pred)
        np.add.at(tables.predicted[axis], (np.full(len(pred), tgt[axis]), pred), 1)
    s.add("cycle_error", mae(back, t.x) * n, n)
    s.add("jitter_source", t.jitter * n, n)
    outputs = {"model": y}
    if ctx.stats is not None:
        performer = ctx.performer
        reference = None if performer is None else (performer.reference, performer.reference_style)
        for name, out in ctx.stats.outputs(t.x, t.src, tgt, reference).items():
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
        "jitter_ratio_per_transfer": m(f"{prefix}jitter_ratio_per_transfer"),
        "jaw_correlation": m(f"{prefix}jaw_correlation"),
        "mouth_correlation": m(f"{prefix}mouth_correlation"),
        "mouth_correlation_moving": m(f"{prefix}mouth_correlation_moving"),
        "closures_kept": m(f"{prefix}closures_kept"),
        **_judged_block(s, prefix, axes),
    }


def _judged_block(s: _Sums, prefix: str, axes: list) -> dict[str, Any]:
    """The share of transfers each judge names the target style (the real takes: their own style)."""
    judged = {j: s.mean(f"{prefix}judged_{j}") for j in JUDGES if s.mean(f"{prefix}judged_{j}") is not None}
    per_axis = {name: {j: s.mean(f"{prefix}judged_{j}_{name}") for j in JUDGES
                       if s.mean(f"{prefix}judged_{j}_{name}") is not None} for name, _ in axes}
    return {"judged_target": judged, "judged_target_per_axis": per_axis,
            "judged_target_lowest": min(judged.values()) if judged else None}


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
        "jitter_ratio_per_transfer": 1.0,
        "jaw_correlation": 1.0 if has_jaw else None,
        "mouth_correlation": 1.0,
        "mouth_correlation_moving": 1.0,
        "closures_kept": 1.0 if s.count.get("closures_kept") else None,
        **_judged_block(s, "captured_", axes),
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
    takes: list[HeldOutTake] | None = None,
    reference: np.ndarray | None = None,
    reference_style: dict[str, str] | None = None,
) -> Evaluation:
    """Measure ``model`` (a :class:`~facts.export.backends.Generator`) on ``store``'s ``split``, or on
    ``takes`` from outside the dataset (the baselines and judges still come from its training split).

    With a ``reference`` (frames of the dataset's controls: a take of the performer of ``takes`` in
    ``reference_style``, by name), every measured take is this performer's: the model and the
    statistics run relative to their face (:mod:`facts.statistics.performer`), and the statistical
    judges read each training take relative to its performer's takes in ``reference_style`` and
    every measured take relative to the reference.

    ``viseme`` / ``style`` are :class:`~facts.evaluation.models.Classifier` (or None: those
    metrics are left out); ``mesh`` a :class:`~facts.render.blendshape_mesh.BlendshapeMesh`
    for the lip gap (default: the bundled ARKit face); ``max_takes`` caps the takes measured.
    """
    from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
    from facts.toolkit.progress import Progress
    from facts.toolkit.rigs import mouth_indices

    axes = _check_fit(model, store, style)
    names = tuple(store.control_names)
    sources: list[int | HeldOutTake] = list(takes) if takes is not None else store.takes.in_split(split).tolist()
    if not sources:
        raise FactsError(f"{store.path}: the {split} split has no takes; hold some out when building the dataset "
                         "(a split column in the manifest) or measure takes from outside it with --takes MANIFEST")
    if max_takes:
        sources = sources[:max_takes]
    notes = []
    if reference is not None and takes is None:
        raise FactsError("a reference take is of the performer of the takes measured: give those takes "
                         "(--takes MANIFEST), not a split of the dataset")
    gap_model, why = lip_gap_for(mesh or BlendshapeMesh.load(default_mesh_dir()), names)
    if gap_model is None:
        notes.append(f"lip closures not measured, nor kept by the baselines: {why}")
    try:
        stats = StyleStats.from_store(store, lip_gap=gap_model)
    except FactsError as e:
        if reference is not None:
            raise FactsError(f"a reference take needs the training split's statistics: {e}") from None
        stats = None
        notes.append(f"no baselines but the unchanged input: {e}")
    performer = None
    if reference is not None:
        performer = Performer.of(stats.statistics, reference, reference_style or {})
    try:
        judges = SplitJudges(store, reference_style=None if performer is None
                             else stats.statistics.indices(performer.reference_style))
        if performer is not None:
            judges.use_reference(performer.reference)
        notes += [f"no statistical judge of {why}" for why in judges.skipped]
    except FactsError as e:
        judges = None
        notes.append(f"no statistical judges: {e}")
    mouth = mouth_indices(store.rig, names)
    ctx = _Context(model, store, axes, [len(labels) for _, labels in axes], names, mouth, jaw_column(names),
                   gap_model, viseme, style, Pairs(store), stats, judges, _paired_groups(names, mouth), performer)
    s = _Sums()
    tables = _Tables.empty(ctx.sizes)
    example: Example | None = None
    per_take: dict[int, Example] = {}
    n_frames = n_transfers = 0
    with Progress(len(sources), "evaluate", "takes") as bar:
        for i, source in enumerate(sources):
            t = _held_out_take(ctx, source) if isinstance(source, HeldOutTake) else _load_take(ctx, source)
            n_frames += len(t.x)
            _measure_captured(ctx, s, t, tables)
            for a, tgt in _targets(t.src, ctx.sizes):
                n_transfers += 1
                y, truth = _measure_transfer(ctx, s, t, a, tgt, tables)
                candidate = Example(t.name, names, store.fps, t.x, y, truth, t.audio,
                                    _style_names(axes, t.src), _style_names(axes, tgt))
                if _better_example(example, truth, axes[a][0]):
                    example = candidate
                if (i in per_take or len(per_take) < EXAMPLE_TAKES) and _better_example(per_take.get(i), truth,
                                                                                         axes[a][0]):
                    per_take[i] = candidate
            bar.update()

    metrics = {
        "model": str(model.source),
        "backend": model.backend,
        "dataset": str(store.path),
        "dataset_fingerprint": store.fingerprint,
        "split": split if takes is None else "held-out",
        "takes": len(sources),
        "frames": int(n_frames),
        "transfers": n_transfers,
        "viseme_classifier": str(viseme.path) if viseme is not None else None,
        "style_classifier": str(style.path) if style is not None else None,
        "lip_gap": None if gap_model is None else {"mesh": gap_model.source, "closed_below": CLOSED_GAP,
                                                   "units": "mesh units (m)"},
        "judges": {"E": "the style classifier E, the most frequent label over its windows",
                   "levels": "logistic regression of per-second means and spreads (training split)",
                   "dynamics": "logistic regression of per-second autocorrelations and velocity spread, "
                               "blind to offsets and gains (training split)",
                   "spectrum": "logistic regression of per-second band shares of the motion and velocity shape, "
                               "blind to offsets and gains (training split)",
                   "relative_to_performer": judges is not None and (judges.performers
                                                                    or performer is not None)},
        "reference": None if performer is None else {"style": dict(performer.reference_style),
                                                     "frames": int(len(performer.reference))},
        "captured": _captured_block(s, axes, viseme is not None, ctx.jaw is not None),
        "transferred": _output_block(s, "", axes, cycle=True),
        "baselines": {b: _output_block(s, f"{b}_", axes, cycle=False) for b in BASELINES if f"{b}_jitter" in s.total},
        "confusion": _confusion(tables, axes) if style is not None else None,
        "paired": _paired_block(s, list(ctx.paired_groups), ctx.axes),
    }
    metrics["verdict"] = verdict(metrics)
    if viseme is None:
        notes.append("no viseme classifier: viseme agreement left out (give --viseme)")
    if style is None:
        notes.append("no style classifier: E's style accuracy left out (give --style-classifier)")
    if not ctx.pairs.available:
        notes.append("no paired ground truth in this dataset (pair groups and warps come from facts synth)")
    return Evaluation(metrics, example, notes, list(per_take.values()))


def held_out_takes(manifest: Any, store: Any) -> list[HeldOutTake]:
    """The takes of ``manifest`` (a path) as :class:`HeldOutTake`: the dataset's controls (matched by
    rig name), resampled to its rate, styled by the manifest's columns for each of its axes, performed by
    the performer its performer column names (:func:`~facts.datasets.styles.performer_column`), if any."""
    from facts.datasets.styles import performer_column
    from facts.toolkit.manifest import read_manifest

    m = read_manifest(manifest)
    who = performer_column(m.style_axes)
    out = []
    for row in m.rows:
        where = f"{m.path}: line {row.line}, take {row.take!r}"
        labels = []
        for axis, names in store.style_axes:
            label = row.styles.get(axis)
            if label not in names:
                raise FactsError(f"{where}: style {axis}={label!r} is not one of the dataset's ({', '.join(names)})")
            labels.append(list(names).index(label))
        try:
            values = dataset_frames(row.animation, store, where, fps=row.fps, names=row.names)
        except FormatError as e:
            raise FactsError(f"{where}: {e}") from None
        out.append(HeldOutTake(row.take, values, np.asarray(labels, np.int64), row.styles.get(who) if who else None))
    if not out:
        raise FactsError(f"{m.path}: no takes")
    return out


def dataset_frames(path: Any, store: Any, where: str, fps: float | None = None, names: Any = None) -> np.ndarray:
    """The frames ``[T, N]`` (float32) of the take at ``path`` as the dataset holds them: its controls
    (matched by rig name) at its rate; ``where`` names the take in errors."""
    from facts.toolkit.curve_resample import resample_clip
    from facts.toolkit.formats import read_clip
    from facts.toolkit.rigs import control_key

    clip = read_clip(path, fps=fps, names=names)
    if abs(clip.fps - store.fps) > 1e-6:
        clip = resample_clip(clip, store.fps)
    keyed = {control_key(n): i for i, n in enumerate(clip.names)}
    cols = [keyed.get(control_key(c)) for c in store.control_names]
    missing = [c for c, i in zip(store.control_names, cols) if i is None]
    if missing:
        raise FactsError(f"{where}: the take lacks {len(missing)} of the dataset's controls ({missing[0]}, ...)")
    return np.asarray(clip.values[:, cols], np.float32)
