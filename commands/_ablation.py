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
- paired ground truth (only a synthetic corpus has it): face and mouth error to the true take.

After the captured data come the unpaired baselines of ``facts evaluate`` (mean style
difference, per-control moment matching) as rows, measured like the arms.

The V the viseme term trains against also reads the viseme columns, which favours that arm,
so each arm is measured a second time with a judge: another V of the same recipe and data,
trained with another seed (:data:`JUDGE_SEED`), that no arm trained against (the ``judge V``
columns).

``ablation.json`` (schema ``facts.ablation`` v2: v1 plus ``judge``, the judge's metrics per
arm) keeps every metrics document. Raises :class:`~facts.toolkit.errors.FactsError` when a
stage fails.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from facts.evaluation.report import read_metrics
from facts.toolkit.atomic import atomic_file

from ._pipeline import Sizes, _net, _schedule, cli, make_dataset, train_classifiers, train_stargan

SCHEMA = "facts.ablation"
VERSION = 2
#: The judge V trains with ``seed + JUDGE_SEED`` (initialisation and sampling; the data are the same).
JUDGE_SEED = 1000
#: (mouth loss, row label), in the paper's row order.
ARMS = (("none", "Ours w/o viseme loss"), ("cosine", "Cosine mouth loss [KEZ*19]"), ("viseme", "Ours full"))
CAPTURED = "Captured data"
#: (``metrics["baselines"]`` and ``metrics["paired"]`` key, row label): the unpaired baselines of
#: ``facts evaluate``, one row each after the captured data (the same in every arm's document).
BASELINE_ROWS = (("mean_shift", "Baseline: input + mean style difference"),
                 ("moment_matching", "Baseline: per-control moment matching"))


def _emotion_acc(block: dict[str, Any]) -> float | None:
    per_axis = block.get("style_acc_per_axis") or {}
    return per_axis["emotion"] if "emotion" in per_axis else block.get("style_acc")


#: (column header, value from (transferred-or-captured block, paired block, the judge's block), format)
COLUMNS = (
    ("visemes vs audio ↑", lambda b, p, j: b.get("viseme_audio_agreement"), "{:.3f}"),
    ("V(G(x)) vs V(x) ↑", lambda b, p, j: b.get("viseme_agreement"), "{:.3f}"),
    ("judge V: vs audio ↑", lambda b, p, j: j.get("viseme_audio_agreement"), "{:.3f}"),
    ("judge V: G(x) vs x ↑", lambda b, p, j: j.get("viseme_agreement"), "{:.3f}"),
    ("bilabial closure ↑", lambda b, p, j: b.get("bilabial_closure"), "{:.3f}"),
    ("emotion acc. (E) ↑", lambda b, p, j: _emotion_acc(b), "{:.3f}"),
    ("style acc. (E) ↑", lambda b, p, j: b.get("style_acc"), "{:.3f}"),
    ("face err. to truth ↓", lambda b, p, j: p.get("face"), "{:.4f}"),
    ("mouth err. to truth ↓", lambda b, p, j: p.get("mouth"), "{:.4f}"),
    ("cycle ↓", lambda b, p, j: b.get("cycle_error"), "{:.4f}"),
    ("jitter ratio", lambda b, p, j: b.get("jitter_ratio"), "{:.3f}"),
)


def _rows(doc: dict[str, Any]) -> dict[str, list[Any]]:
    """Row label -> cell values of one seed's ``ablation.json`` content (arms in the paper's order)."""
    results, judged = doc["results"], doc.get("judge") or {}
    rows: dict[str, list[Any]] = {}
    for loss, label in ARMS:
        if loss in results:
            m, j = results[loss], (judged.get(loss) or {}).get("transferred") or {}
            paired = (m.get("paired") or {}).get("model", {})
            rows[label] = [get(m["transferred"], paired, j) for _, get, _ in COLUMNS]
    if results:
        loss, m = next(iter(results.items()))
        j = (judged.get(loss) or {}).get("captured") or {}
        # the real source takes, untransferred: against the true target take that is the unchanged-input baseline
        paired = (m.get("paired") or {}).get("unchanged", {})
        rows[CAPTURED] = [get(m["captured"], paired, j) for _, get, _ in COLUMNS]
        judged_base = (judged.get(loss) or {}).get("baselines") or {}
        for key, label in BASELINE_ROWS:
            block = (m.get("baselines") or {}).get(key)
            if block:
                paired = (m.get("paired") or {}).get(key, {})
                rows[label] = [get(block, paired, judged_base.get(key) or {}) for _, get, _ in COLUMNS]
    return rows


def _header() -> list[str]:
    return ["| method | " + " | ".join(c for c, _, _ in COLUMNS) + " |", "| --- |" + " ---: |" * len(COLUMNS)]


def table_lines(doc: dict[str, Any]) -> list[str]:
    """A Markdown table of one seed's ``ablation.json`` content: one row per arm, then the captured
    data and the unpaired baselines."""
    lines = _header()
    for label, values in _rows(doc).items():
        lines.append(f"| {label} | " + " | ".join("-" if v is None else f.format(v)
                                                   for v, (_, _, f) in zip(values, COLUMNS)) + " |")
    return lines


def mean_table_lines(docs: list[dict[str, Any]]) -> list[str]:
    """:func:`table_lines` over several seeds' documents: each cell the mean and (min..max)."""
    def cell(fmt: str, values: list[Any]) -> str:
        v = [x for x in values if x is not None]
        if not v:
            return "-"
        return f"{fmt.format(sum(v) / len(v))} ({fmt.format(min(v))}..{fmt.format(max(v))})"

    per_seed = [_rows(d) for d in docs]
    lines = _header()
    for label in per_seed[0]:
        if all(label in r for r in per_seed):
            cells = [cell(f, [r[label][i] for r in per_seed]) for i, (_, _, f) in enumerate(COLUMNS)]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def run_ablation(
    root: Path, sizes: Sizes, seed: int = 0, losses: tuple[str, ...] = ("none", "cosine", "viseme"),
    overrides: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Run the whole ablation under ``root``; write and return ``ablation.json``'s content.

    ``overrides`` (``key=value``) change every arm's G recipe alike (they are recorded)."""
    start = time.perf_counter()
    log: list[tuple[str, float]] = []
    _, data = make_dataset(root, sizes, seed, log)
    viseme, style = train_classifiers(root, data, sizes, seed, log)
    judge_run = root / "runs" / "viseme-judge"
    cli(["train", "viseme", "--data", str(data), "--run", str(judge_run),
         *_net(sizes, seed + JUDGE_SEED, "viseme.toml"), *_schedule(sizes.viseme_steps)], log)
    judge = judge_run / "best.safetensors"
    results: dict[str, dict[str, Any]] = {}
    judged: dict[str, dict[str, Any]] = {}
    for loss in losses:
        ckpt = train_stargan(root / "runs" / f"stargan-{loss}", data, sizes, viseme, style, loss, seed, log,
                             overrides)
        report = root / "reports" / loss
        cli(["evaluate", str(ckpt), str(data), "-o", str(report), "--no-pictures"], log)
        results[loss] = read_metrics(report / "metrics.json")
        cli(["evaluate", str(ckpt), str(data), "-o", str(report) + "-judge", "--viseme", str(judge),
             "--no-pictures"], log)
        judged[loss] = read_metrics(Path(str(report) + "-judge") / "metrics.json")
    doc = {
        "schema": SCHEMA, "version": VERSION, "seed": seed, "sizes": {k: v for k, v in sizes.__dict__.items()},
        "overrides": list(overrides),
        "seconds": round(time.perf_counter() - start, 1),
        "stages": [{"stage": s, "seconds": round(t, 1)} for s, t in log],
        "results": results,
        "judge": judged,
    }
    with atomic_file(root / "ablation.json") as tmp:
        tmp.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return doc
