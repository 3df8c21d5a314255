"""The evaluation's outputs: ``metrics.json``, the on-screen table and ``report.md`` with pictures.

- :func:`write_metrics` / :func:`read_metrics`: ``metrics.json``, schema ``facts.metrics``
  version 4 (the metrics of :func:`facts.evaluation.runner.evaluate` plus the schema fields;
  v2 added the content metrics, the ``baselines`` block and the moment-matching baseline; v3
  the statistical judges' ``judged_target`` of every output, the spectral-matching baseline, the
  baselines as ``facts transfer --method`` runs them (clipped, closure-safe) and the
  ``verdict``; v4 the verdict's ``outcome``, ``ahead`` and ``beaten_by``; v1 to v3 files are
  still read); the reader refuses other schemas and versions
  (:class:`SchemaVersionError`).
- :func:`summary_lines`: the table printed on screen (captured data, the model's transfers
  and the baselines', and the paired ground-truth errors of the model and the baselines).
- :func:`write_report`: ``report.md`` beside ``metrics.json`` with its pictures: curves of
  chosen controls before and after transfer (and the true target take) over the shaded
  viseme timeline, the training curves of the run's ``metrics.jsonl``, the style confusion
  tables, and a source / transferred face preview (GIF and PNG strip, ``facts preview`` on
  the bundled ARKit mesh). Pictures need matplotlib (the ``plots`` extra); without it the
  report says so and keeps the tables. Beside it ``report.html``, the same page for a browser
  with face videos with sound (:mod:`facts.evaluation.html_report`; the ``video`` extra).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FactsError, FormatError, MissingDependencyError, SchemaVersionError
from facts.toolkit.json_input import read_json

from .html_report import HTML_FILE, write_html_report, write_videos

SCHEMA = "facts.metrics"
VERSION = 4
KNOWN_VERSIONS = (1, 2, 3, 4)
METRICS_FILE = "metrics.json"
REPORT_FILE = "report.md"
#: Lip-sync controls always drawn in the curve plot, when the rig has them.
CURVE_CONTROLS = ("jawOpen", "mouthClose")
#: Rows of the on-screen table: (key, label, format).
ROWS = (
    ("style_acc", "style accuracy (E, per window)", "{:.3f}"),
    ("viseme_agreement", "viseme agreement V(G(x,s')) vs V(x)", "{:.3f}"),
    ("viseme_audio_agreement", "viseme agreement vs audio", "{:.3f}"),
    ("bilabial_closure", "bilabial closure (frames)", "{:.3f}"),
    ("bilabial_closure_spans", "bilabial closure (p b m spans)", "{:.3f}"),
    ("mouth_error", "mouth-control change (MAE)", "{:.4f}"),
    ("cycle_error", "cycle error (MAE)", "{:.4f}"),
    ("jitter", "jitter (mean abs. 2nd difference)", "{:.5f}"),
    ("jitter_ratio", "jitter ratio to source (pooled over frames)", "{:.3f}"),
    ("jitter_ratio_per_transfer", "jitter ratio to source (mean per transfer)", "{:.3f}"),
    ("jaw_correlation", "jawOpen correlation with the input", "{:.3f}"),
    ("mouth_correlation", "mouth correlation with the input", "{:.3f}"),
    ("mouth_correlation_moving", "  the same, controls the output holds still left out", "{:.3f}"),
    ("closures_kept", "lip closures kept (< 3 mm)", "{:.3f}"),
)
#: The baselines' columns beside the model's: ``metrics["baselines"]`` key and short header.
BASELINE_COLUMNS = (("unchanged", "unchanged"), ("mean_shift", "mean shift"), ("moment_matching", "moments"),
                    ("spectral_matching", "spectral"))
#: The judges' rows: ``judged_target`` key and label.
JUDGE_ROWS = (("E", "judged the target: E"), ("levels", "judged the target: levels judge"),
              ("dynamics", "judged the target: dynamics judge"), ("spectrum", "judged the target: spectrum judge"))


#: The paired ground-truth comparison's rows: ``metrics["paired"]`` key and label.
PAIRED_ROWS = (
    ("model", "model"),
    ("unchanged", "baseline: unchanged input"),
    ("mean_shift", "baseline: input + mean style difference (train split)"),
    ("moment_matching", "baseline: per-control moment matching (train split)"),
    ("spectral_matching", "baseline: spectral matching (train split)"),
)


def _clean(obj: Any) -> Any:
    """JSON-safe copy: NaN and infinity become null, NumPy scalars plain numbers."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return None if not math.isfinite(float(obj)) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def write_metrics(path: str | os.PathLike[str], metrics: dict[str, Any]) -> Path:
    """Write ``metrics`` as ``metrics.json`` (schema first) atomically; return the path."""
    path = Path(path)
    doc = {"schema": SCHEMA, "version": VERSION, **_clean(metrics)}
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return path


def read_metrics(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a ``metrics.json``; refuse other schemas and unknown versions."""
    path = Path(path)
    doc = read_json(path, "metrics file")
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise FormatError(path, f"not a facts metrics file (schema is not {SCHEMA!r})")
    if doc.get("version") not in KNOWN_VERSIONS:
        raise SchemaVersionError(path, SCHEMA, doc.get("version"), KNOWN_VERSIONS)
    return doc


def _fmt(fmt: str, v: Any) -> str:
    return "-" if v is None else fmt.format(v)


def summary_lines(metrics: dict[str, Any]) -> list[str]:
    """The table shown on screen (also the top of ``report.md``)."""
    cols = _columns(metrics)
    w = max(len(label) for label in [r[1] for r in ROWS] + [r[1] for r in PAIRED_ROWS] + [r[1] for r in JUDGE_ROWS])
    ref = metrics.get("reference")
    relative = (", model, statistics and judges relative to a reference take in "
                + ",".join(f"{a}={v}" for a, v in ref["style"].items())) if ref else ""
    lines = [
        f"{metrics['takes']} {metrics['split']} takes, {metrics['frames']} frames, {metrics['transfers']} transfers"
        + relative,
        f"{'metric':<{w}}" + "".join(f"  {head:>11}" for head, _ in cols),
    ]
    for key, label, fmt in ROWS:
        lines.append(f"{label:<{w}}" + "".join(f"  {_fmt(fmt, block.get(key)):>11}" for _, block in cols))
    for axis in (metrics["transferred"].get("style_acc_per_axis") or {}):
        cells = [(block.get("style_acc_per_axis") or {}).get(axis) for _, block in cols]
        lines.append(f"{'  style accuracy, ' + axis:<{w}}" + "".join(f"  {_fmt('{:.3f}', v):>11}" for v in cells))
    for key, label in JUDGE_ROWS:
        cells = [(block.get("judged_target") or {}).get(key) for _, block in cols]
        if any(v is not None for v in cells):
            lines.append(f"{label:<{w}}" + "".join(f"  {_fmt('{:.3f}', v):>11}" for v in cells))
    if any(block.get("judged_target_lowest") is not None for _, block in cols):
        lines.append(f"{'judged the target: lowest judge':<{w}}"
                     + "".join(f"  {_fmt('{:.3f}', block.get('judged_target_lowest')):>11}" for _, block in cols))
    paired = metrics.get("paired")
    if paired:
        lines.append("")
        lines.append(f"error to the true target-style take (MAE, {paired['pairs']} pairs):")
        parts = _paired_parts(paired)
        lines.append(f"{'':<{w}}" + "".join(f"  {p:>10}" for p in parts))
        for what, label in PAIRED_ROWS:
            e = paired.get(what) or {}
            lines.append(f"{label:<{w}}" + "".join(f"  {_fmt('{:.4f}', e.get(p)):>10}" for p in parts))
        lines += ["whole face by the axis that changed:", *(f"  {line}" for line in _by_axis_lines(paired))]
    if metrics.get("verdict"):
        lines += ["", metrics["verdict"]["line"]]
    return lines


def _paired_parts(paired: dict[str, Any]) -> list[str]:
    """The parts of the face the paired errors cover (``face``, ``mouth``, then eyes and brows
    where the rig has them), in the model row's order."""
    return [k for k in (paired.get("model") or {}) if k != "face_by_axis"] or ["face", "mouth"]


def _by_axis_lines(paired: dict[str, Any]) -> list[str]:
    """One line per changed axis: the face's paired error of the model and each baseline."""
    axes = list(((paired.get("model") or {}).get("face_by_axis") or {}))
    out = []
    for axis in axes:
        cells = [f"{label.split(' (')[0].replace('baseline: ', '')} "
                 f"{_fmt('{:.4f}', ((paired.get(what) or {}).get('face_by_axis') or {}).get(axis))}"
                 for what, label in PAIRED_ROWS]
        out.append(f"{axis} changed: " + ", ".join(cells))
    return out


def _columns(metrics: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """(header, metrics block) of each column: captured, the model's transfers, each baseline present."""
    base = metrics.get("baselines") or {}
    return [("captured", metrics["captured"]), ("transferred", metrics["transferred"])] + [
        (head, base[key]) for key, head in BASELINE_COLUMNS if key in base
    ]


def headline_lines(metrics: dict[str, Any]) -> list[str]:
    """A few lines with the figures that matter most (what ``facts demo`` ends with)."""
    cap, tr = metrics["captured"], metrics["transferred"]
    f3 = lambda v: _fmt("{:.3f}", v)  # noqa: E731
    lines = [
        f"style accuracy (E) {f3(tr.get('style_acc'))} (on real takes {f3(cap.get('style_acc'))})",
        f"viseme agreement with the source {f3(tr.get('viseme_agreement'))}, with the audio "
        f"{f3(tr.get('viseme_audio_agreement'))} (real takes {f3(cap.get('viseme_audio_agreement'))})",
        f"bilabial closure {f3(tr.get('bilabial_closure'))} of p b m frames "
        f"(real takes {f3(cap.get('bilabial_closure'))})",
        f"cycle error {_fmt('{:.4f}', tr.get('cycle_error'))}, jitter ratio {f3(tr.get('jitter_ratio'))} "
        f"(each transfer's, on average {f3(tr.get('jitter_ratio_per_transfer'))})",
    ]
    paired = metrics.get("paired")
    if paired:
        face = {k: (paired.get(k) or {}).get("face")
                for k in ("model", "unchanged", "mean_shift", "moment_matching", "spectral_matching")}
        lines.append("error to the true target take (face MAE): model "
                     f"{_fmt('{:.4f}', face['model'])}, unchanged input {_fmt('{:.4f}', face['unchanged'])}, "
                     f"input + mean style difference {_fmt('{:.4f}', face['mean_shift'])}, "
                     f"moment matching {_fmt('{:.4f}', face['moment_matching'])}, "
                     f"spectral matching {_fmt('{:.4f}', face['spectral_matching'])}")
    tr = metrics["transferred"]
    if tr.get("jaw_correlation") is not None or tr.get("closures_kept") is not None:
        lines.append(f"content kept: jawOpen correlation {f3(tr.get('jaw_correlation'))}, mouth correlation "
                     f"{f3(tr.get('mouth_correlation'))} ({f3(tr.get('mouth_correlation_moving'))} over the controls "
                     f"it keeps moving), lip closures kept {f3(tr.get('closures_kept'))}")
    judged = tr.get("judged_target") or {}
    if judged:
        lines.append("judged the target style: " + ", ".join(f"{j} {f3(v)}" for j, v in judged.items())
                     + f" (lowest {f3(tr.get('judged_target_lowest'))})")
    if metrics.get("verdict"):
        lines.append(metrics["verdict"]["line"])
    return lines


def _curve_controls(ex: Any) -> list[str]:
    """jawOpen and mouthClose (lip-sync), then the two controls the transfer changed most."""
    fixed = [c for c in CURVE_CONTROLS[:2] if c in ex.names]
    change = np.abs(np.asarray(ex.transferred) - np.asarray(ex.source)).mean(0)
    ranked = [ex.names[i] for i in np.argsort(-change) if ex.names[i] not in fixed]
    return fixed + ranked[: max(2, 4 - len(fixed))]


def _markdown_table(metrics: dict[str, Any]) -> list[str]:
    cols = _columns(metrics)
    heads = ["captured data", "transferred"] + [f"baseline: {h}" for h, _ in cols[2:]]
    out = ["| metric | " + " | ".join(heads) + " |", "| --- |" + " ---: |" * len(cols)]
    for key, label, fmt in ROWS:
        out.append(f"| {label} | " + " | ".join(_fmt(fmt, block.get(key)) for _, block in cols) + " |")
    for axis in (metrics["transferred"].get("style_acc_per_axis") or {}):
        cells = [(block.get("style_acc_per_axis") or {}).get(axis) for _, block in cols]
        out.append(f"| style accuracy, {axis} axis | " + " | ".join(_fmt("{:.3f}", v) for v in cells) + " |")
    for key, label in (*JUDGE_ROWS, ("lowest", "judged the target: lowest judge")):
        cells = [block.get("judged_target_lowest") if key == "lowest" else (block.get("judged_target") or {}).get(key)
                 for _, block in cols]
        if any(v is not None for v in cells):
            out.append(f"| {label} | " + " | ".join(_fmt("{:.3f}", v) for v in cells) + " |")
    if metrics.get("verdict"):
        out += ["", f"**{metrics['verdict']['line']}**"]
    paired = metrics.get("paired")
    if paired:
        title = f"Error to the true take in the target style (mean absolute, raw units, {paired['pairs']} pairs):"
        parts = _paired_parts(paired)
        heads = ["whole face" if p == "face" else p for p in parts]
        out += ["", title, "", "| | " + " | ".join(heads) + " |", "| --- |" + " ---: |" * len(parts)]
        for what, label in PAIRED_ROWS:
            e = paired.get(what) or {}
            out.append(f"| {label} | " + " | ".join(_fmt("{:.4f}", e.get(p)) for p in parts) + " |")
        out += ["", "Whole face by the axis that changed:", "", *(f"- {line}" for line in _by_axis_lines(paired))]
    return out


def _confusion_tables(metrics: dict[str, Any]) -> list[str]:
    out: list[str] = []
    for axis, c in (metrics.get("confusion") or {}).items():
        labels = c["labels"]
        out += ["", f"Style accuracy on the **{axis}** axis by source (rows) and target (columns); "
                "the diagonal sends a take to its own style:", "",
                "| source \\ target | " + " | ".join(labels) + " |", "| --- |" + " ---: |" * len(labels)]
        for lab, row in zip(labels, c["transfer_accuracy"]):
            out.append(f"| {lab} | " + " | ".join(_fmt("{:.2f}", v) for v in row) + " |")
    return out


def _training_keys(jsonl: Path) -> list[str]:
    """Metrics logged in only one phase (train or val), so one panel holds one series."""
    from facts.render.plots import read_training_log as read_log

    by_phase: dict[str, set[str]] = {}
    for row in read_log(jsonl):
        keys = {k for k, v in row.items() if isinstance(v, (int, float)) and k not in ("step", "time", "lr")}
        by_phase.setdefault(str(row.get("phase", "")), set()).update(keys)
    val, train = by_phase.get("val", set()), by_phase.get("train", set())
    preferred = ("style_acc", "viseme_agreement", "d_style_acc", "g_cls", "d_cls", "g_cyc", "g_mouth", "g_adv")
    unique = (val - train) | (train - val)
    keys = [k for k in preferred if k in unique]
    return keys[:6] or sorted(unique)[:4]


def _face_preview(out: Path, source: Any, transferred: Any, seconds: float) -> None:
    """``preview.gif`` and ``preview.png`` in ``out``: the source and transferred faces side by side."""
    from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
    from facts.render.image_io import hstack, vstack, write_gif, write_png
    from facts.render.takes import render_takes

    fps = 15.0
    panels = render_takes(BlendshapeMesh.load(default_mesh_dir()), [source, transferred], ["source", "transferred"],
                          fps=fps, seconds=seconds, size=160)
    write_gif(out / "preview.gif", [hstack(list(frame)) for frame in panels], fps)
    picked = np.unique(np.linspace(0, len(panels) - 1, min(6, len(panels))).round().astype(int))
    write_png(out / "preview.png", vstack([hstack(list(panels[picked, k])) for k in range(panels.shape[1])]))


def _pictures(out: Path, metrics: dict[str, Any], evaluation: Any, run_dir: Path | None) -> tuple[list[str], list[str]]:
    """Write the pictures; return the Markdown lines and notes about pictures left out."""
    from facts.render.plots import plot_confusion, plot_curves, plot_training_curves
    from facts.toolkit.clip import Clip

    md: list[str] = []
    notes: list[str] = []
    ex = evaluation.example
    if ex is not None:
        clips = {"source": Clip(ex.source, ex.names, ex.fps), "transferred": Clip(ex.transferred, ex.names, ex.fps)}
        if ex.truth is not None:
            clips["true target take"] = Clip(ex.truth, ex.names, ex.fps)
        plot_curves(out / "curves.png", clips, _curve_controls(ex), ex.audio_visemes, ex.fps)
        style = ", ".join(f"{k}={v}" for k, v in ex.target_style.items() if ex.source_style.get(k) != v)
        md += ["## Curves", "",
               f"Take `{ex.take}` ({', '.join(f'{k}={v}' for k, v in ex.source_style.items())}) "
               f"transferred to {style}; shading: the aligned audio visemes.", "", "![curves](curves.png)", ""]
        try:
            _face_preview(out, clips["source"], clips["transferred"], min(3.0, ex.source.shape[0] / ex.fps))
            md += ["## Face preview", "", "Source (left) and transferred (right) on the bundled ARKit face:", "",
                   "![preview](preview.gif)", "", "![strip](preview.png)", ""]
        except FactsError as e:
            notes.append(f"the face preview failed: {e}")
    if run_dir is not None:
        keys = _training_keys(run_dir / "metrics.jsonl")
        if keys:
            plot_training_curves(out / "training.png", run_dir / "metrics.jsonl", keys)
            md += ["## Training", "", f"From `{run_dir / 'metrics.jsonl'}`:", "", "![training](training.png)", ""]
    for axis, c in (metrics.get("confusion") or {}).items():
        counts = np.asarray(c["predicted_counts"], np.float64)
        if counts.sum() == 0:
            continue
        rates = counts / np.maximum(counts.sum(1, keepdims=True), 1)
        plot_confusion(out / f"confusion-{axis}.png", rates, [f"target {v}" for v in c["labels"]],
                       [f"E says {v}" for v in c["labels"]], title=f"style classifier on transferred takes: {axis}")
        md += [f"![confusion {axis}](confusion-{axis}.png)", ""]
    return md, notes


def write_report(out: str | os.PathLike[str], metrics: dict[str, Any], evaluation: Any,
                 run_dir: Path | None = None, pictures: bool = True) -> Path:
    """Write ``metrics.json``, ``report.md`` and ``report.html`` into folder ``out``; return report.md's path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_metrics(out / METRICS_FILE, metrics)
    md = ["# facts evaluate", "",
          f"Model `{metrics['model']}` ({metrics['backend']}) on `{metrics['dataset']}`, split {metrics['split']}. "
          "Errors are mean absolute differences in raw rig units; the captured column measures the real "
          "takes themselves.", "", *_markdown_table(metrics), *_confusion_tables(metrics), ""]
    notes = list(evaluation.notes)
    if pictures:
        try:
            pics, more = _pictures(out, metrics, evaluation, run_dir)
            md += pics
            notes += more
        except MissingDependencyError as e:
            notes.append(f"no pictures: {e}")
        videos, more = write_videos(out, evaluation, metrics)
        md += videos
        notes += more
    if notes:
        md += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    gap = metrics.get("lip_gap")
    lips = (f"under {gap['closed_below'] * 1000:g} mm on `{gap['mesh']}`" if gap
            else "closed (not measured here: no face mesh tells the lips' gap from these controls)")
    md += ["Definitions: style accuracy is the independent style classifier's recognition of the target label on the "
           "changed axis; viseme agreement compares top visemes frame by frame; bilabial closure is the share of "
           f"frames (or p b m spans) the aligned audio calls bilabial whose midline lip gap is {lips}; "
           "jitter is the mean absolute second difference over time (its ratio to the source pooled over every "
           "frame, and each transfer's averaged); the correlations are Pearson's between input "
           "and output (jawOpen, and the mean over the mouth controls that move in the input); lip closures kept is "
           "the share of the input's closed-lip frames that stay closed. Baselines: the unchanged input and the "
           "statistics of the training split as facts transfer --method runs them: the mean shift (the mean style "
           "difference added), per-control moment matching ((x - mean_s) / sd_s * sd_t + mean_t) and spectral "
           "matching (the motion's spectrum reshaped to the target's, then moment matching), clipped to the "
           "training range widened to the take's own span (with a reference take, to the rig's range)"
           + (", keeping closed lips closed." if gap else "."), ""]
    path = out / REPORT_FILE
    with atomic_file(path) as tmp:
        tmp.write_text("\n".join(md), encoding="utf-8")
    write_html_report(out / HTML_FILE, md)
    return path
