"""The paper's ablation (Table 1) on the synthetic paired corpus: three mouth losses, one table.

:func:`run_ablation` builds one corpus and dataset, trains the viseme and style classifiers
once, then trains a StarGAN per mouth loss (``none``: the paper's "w/o viseme loss",
``cosine``: NSPVD's cosine mouth loss, ``viseme``: FACTS in full) with identical data, seeds,
sizes and steps, and measures each final checkpoint with ``facts evaluate``. The captured
data (the real source takes, i.e. the identity transfer) is the reference row, as in the
paper. :func:`table_lines` lays the results out with the Table 1 analogues as columns:

- lip-sync (the paper's LSE-D / LSE-C, which need SyncNet renders): viseme agreement with the
  audio, viseme agreement with the source V(G(x, s')) vs V(x), bilabial closure;
- emotion clarity (the paper's Emo-P from EmoNet): the style classifier E's accuracy on the
  emotion axis (all axes when there is no ``emotion`` axis);
- paired ground truth (only a synthetic corpus has it): mouth error to the true take.

``ablation.json`` (schema ``facts.ablation`` v1) keeps every metrics document. Raises
:class:`~facts.toolkit.errors.FactsError` when a stage fails.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from facts.toolkit.atomic import atomic_file

from ._pipeline import Sizes, cli, make_dataset, train_classifiers, train_stargan
from facts.evaluation.report import read_metrics

SCHEMA = "facts.ablation"
VERSION = 1
#: (mouth loss, row label), in the paper's row order.
ARMS = (("none", "Ours w/o viseme loss"), ("cosine", "Cosine mouth loss [KEZ*19]"), ("viseme", "Ours full"))
CAPTURED = "Captured data"


def _emotion_acc(block: dict[str, Any]) -> float | None:
    per_axis = block.get("style_acc_per_axis") or {}
    return per_axis["emotion"] if "emotion" in per_axis else block.get("style_acc")


#: (column header, value from (transferred-or-captured block, paired block), format)
COLUMNS = (
    ("visemes vs audio ↑", lambda b, p: b.get("viseme_audio_agreement"), "{:.3f}"),
    ("V(G(x)) vs V(x) ↑", lambda b, p: b.get("viseme_agreement"), "{:.3f}"),
    ("bilabial closure ↑", lambda b, p: b.get("bilabial_closure"), "{:.3f}"),
    ("emotion acc. (E) ↑", lambda b, p: _emotion_acc(b), "{:.3f}"),
    ("style acc. (E) ↑", lambda b, p: b.get("style_acc"), "{:.3f}"),
    ("mouth err. to truth ↓", lambda b, p: p.get("mouth"), "{:.4f}"),
    ("cycle ↓", lambda b, p: b.get("cycle_error"), "{:.4f}"),
    ("jitter ratio", lambda b, p: b.get("jitter_ratio"), "{:.3f}"),
)


def _cell(fmt: str, v: Any) -> str:
    return "-" if v is None else fmt.format(v)


def table_lines(results: dict[str, dict[str, Any]]) -> list[str]:
    """A Markdown table: one row per mouth loss in ``results`` (loss -> metrics), then captured data."""
    head = "| method | " + " | ".join(c for c, _, _ in COLUMNS) + " |"
    lines = [head, "| --- |" + " ---: |" * len(COLUMNS)]
    for loss, label in ARMS:
        if loss in results:
            m = results[loss]
            paired = (m.get("paired") or {}).get("model", {})
            lines.append(f"| {label} | " + " | ".join(_cell(f, get(m["transferred"], paired)) for _, get, f in COLUMNS) + " |")
    if results:
        m = next(iter(results.values()))
        # the real source takes, untransferred: against the true target take that is the unchanged-input baseline
        paired = (m.get("paired") or {}).get("unchanged", {})
        lines.append(f"| {CAPTURED} | " + " | ".join(_cell(f, get(m["captured"], paired)) for _, get, f in COLUMNS) + " |")
    return lines


def mean_table_lines(runs: list[dict[str, dict[str, Any]]]) -> list[str]:
    """:func:`table_lines` over several seeds' results: each cell the mean and (min..max)."""
    def cell(fmt: str, values: list[Any]) -> str:
        v = [x for x in values if x is not None]
        if not v:
            return "-"
        return f"{fmt.format(sum(v) / len(v))} ({fmt.format(min(v))}..{fmt.format(max(v))})"

    head = "| method | " + " | ".join(c for c, _, _ in COLUMNS) + " |"
    lines = [head, "| --- |" + " ---: |" * len(COLUMNS)]
    for loss, label in ARMS:
        if all(loss in r for r in runs):
            cells = [cell(f, [get(r[loss]["transferred"], (r[loss].get("paired") or {}).get("model", {})) for r in runs])
                     for _, get, f in COLUMNS]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    firsts = [next(iter(r.values())) for r in runs]
    cells = [cell(f, [get(m["captured"], (m.get("paired") or {}).get("unchanged", {})) for m in firsts])
             for _, get, f in COLUMNS]
    lines.append(f"| {CAPTURED} | " + " | ".join(cells) + " |")
    return lines


def run_ablation(root: Path, sizes: Sizes, seed: int = 0, losses: tuple[str, ...] = ("none", "cosine", "viseme")) -> dict[str, Any]:
    """Run the whole ablation under ``root``; write and return ``ablation.json``'s content."""
    start = time.perf_counter()
    log: list[tuple[str, float]] = []
    _, data = make_dataset(root, sizes, seed, log)
    viseme, style = train_classifiers(root, data, sizes, seed, log)
    results: dict[str, dict[str, Any]] = {}
    for loss in losses:
        ckpt = train_stargan(root / "runs" / f"stargan-{loss}", data, sizes, viseme, style, loss, seed, log)
        report = root / "reports" / loss
        cli(["evaluate", str(ckpt), str(data), "-o", str(report), "--no-pictures"], log)
        results[loss] = read_metrics(report / "metrics.json")
    doc = {
        "schema": SCHEMA, "version": VERSION, "seed": seed, "sizes": {k: v for k, v in sizes.__dict__.items()},
        "seconds": round(time.perf_counter() - start, 1),
        "stages": [{"stage": s, "seconds": round(t, 1)} for s, t in log],
        "results": results,
    }
    with atomic_file(root / "ablation.json") as tmp:
        tmp.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return doc
