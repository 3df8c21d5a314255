"""Real takes: the statistics with each way of keeping closed lips closed, judged as ``facts evaluate`` judges.

``facts transfer --method`` keeps closed lips by a share per frame over every lip control (every
closed frame kept; ``--closures frame``, the default and the evaluation's baselines) or, with
``--closures take``, by one share for the whole take on the speech controls, as the real-takes
recipe's generator does (:meth:`facts.statistics.closure.ClosureKeeping.on_speech`). This script
sends every held-out take of every fold of ``experiments/real_takes.py``'s work folder to every other
emotion by moment matching and spectral matching each way, and without closure keeping, and
prints per method and way: how many transfers each of the evaluation's statistical judges (fitted on
the fold's training split, :class:`facts.evaluation.judging.SplitJudges`) names the target, the
lowest (all three at once), the mouth's correlation with the input (all its moving controls, and
leaving out those the output holds still), the closed frames kept closed and the jitter ratio
(pooled over frames).

    .venv/bin/python experiments/statistics_closures.py -o out/real-takes [-o MORE ...] [--protocol split]

Run it after ``experiments/real_takes.py`` with the same ``-o`` (each, when its folds ran in several
processes) and protocol; it trains nothing, and its figures do not depend on a seed.
"""

from __future__ import annotations

import argparse
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from facts.datasets.store import open_dataset
from facts.devkit.cli_runs import add_work_folders, run_facts, work_folds
from facts.evaluation.judging import SplitJudges
from facts.evaluation.metrics import closures_kept, jitter_abs, mouth_correlation
from facts.evaluation.runner import held_out_takes
from facts.statistics.closure import ClosureKeeping
from facts.statistics.fit import read_statistics
from facts.statistics.methods import transfer_by_statistics
from facts.toolkit.rigs import mouth_indices

METHODS = {"moments": "moment matching", "spectral": "spectral matching"}
WAYS = ("frame", "take", "none")
FAMILIES = ("levels", "dynamics", "spectrum")


def measure_fold(fold: Path, sums: dict[tuple[str, str], Counter]) -> None:
    """Add ``fold``'s held-out transfers by each method and way to ``sums`` ((method, way) -> sums)."""
    store = open_dataset(fold / "ds")
    stats_path = fold / "statistics.json"
    if not stats_path.is_file():
        run_facts(["fit-statistics", str(fold / "ds"), "-o", str(stats_path)], fold / "log.txt")
    stats = read_statistics(stats_path)
    if stats.lip_gap is None:
        raise SystemExit(f"{stats_path}: no lip-gap model, so no closures to keep")
    names = list(store.control_names)
    labels = list(store.style_axes[0][1])
    mouth = mouth_indices(store.rig, names)
    judges = SplitJudges(store)
    ways = {"frame": True, "take": ClosureKeeping.on_speech(stats.rig, names), "none": False}
    for take in held_out_takes(fold / "held-out.csv", store):
        x = np.asarray(take.values, np.float64)
        source = labels[int(take.style[0])]
        gap_in = stats.lip_gap.gap(x)
        for target in (e for e in labels if e != source):
            for method in METHODS:
                for way, closures in ways.items():
                    y = np.asarray(transfer_by_statistics(x, stats, {"emotion": source}, {"emotion": target},
                                                          method, closures=closures), np.float64)
                    s = sums[(method, way)]
                    right = {f: label == labels.index(target)
                             for f, label in judges.judge(y, 0, take.style, take.performer).items()}
                    for family in FAMILIES:
                        s[family] += right.get(family, False)
                    s["lowest"] += all(right.get(f, False) for f in FAMILIES)
                    s["n"] += 1
                    s["mouth"] += mouth_correlation(x, y, mouth) or 0.0
                    s["moving"] += mouth_correlation(x, y, mouth, still_outputs=False) or 0.0
                    kept, closed = closures_kept(gap_in, stats.lip_gap.gap(y))
                    s["kept"] += kept
                    s["closed"] += closed
                    s["jitter_out"] += jitter_abs(y) * len(x)
                    s["jitter_in"] += jitter_abs(x) * len(x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_work_folders(ap)
    args = ap.parse_args()
    folds = work_folds(args)
    sums: dict[tuple[str, str], Counter] = defaultdict(Counter)
    for fold in folds:
        measure_fold(fold, sums)
    print(f"{args.protocol}: {len(folds)} folds; the statistics by way of keeping closures "
          "(frame: facts transfer --method's default; take: --closures take; none: not kept)")
    print("| method | closures | transfers | levels | dynamics | spectrum | lowest | mouth corr. | "
          "mouth corr., moving | closures kept | jitter ratio |")
    print("| --- | --- |" + " ---: |" * 9)
    for (method, way), s in sorted(sums.items(), key=lambda kv: (kv[0][0], WAYS.index(kv[0][1]))):
        n = s["n"]
        print(f"| {METHODS[method]} | {way} | {n} | {s['levels']} | {s['dynamics']} | {s['spectrum']} | "
              f"{s['lowest']} | {s['mouth'] / n:.3f} | {s['moving'] / n:.3f} | "
              f"{s['kept'] / max(s['closed'], 1):.3f} | {s['jitter_out'] / max(s['jitter_in'], 1e-12):.3f} |")


if __name__ == "__main__":
    main()
