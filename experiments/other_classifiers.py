"""Real takes: the held-out transfers of ``experiments/real_takes.py`` judged by classifiers of other families.

``facts evaluate``'s statistical judges are logistic regressions, and a recipe chosen by them could
lean on what a logistic regression reads. This script judges the same transfers by three
classifiers of other families over the same per-second features
(:func:`facts.evaluation.judges.features`: levels, dynamics, spectrum), each fitted on the fold's
training takes, the features standardised by their spread over the training windows (floored as
the judges floor it, :data:`facts.evaluation.judges.SCALE_FLOOR`):

- ``neighbours``: each window's 15 nearest training windows vote; the votes are pooled over the take;
- ``centroid``: each window goes to the nearest emotion's mean window; the take's majority;
- ``naive_bayes``: Gaussian, a mean and a variance per feature and emotion; the log-likelihoods are
  summed over the take's windows.

For each seed every held-out take of every fold is sent to every other emotion by G (the fold's
export for the recipe and overrides, named as ``real_takes.py`` names it) and by the statistics as
``facts transfer --method`` runs them (mean offset, moment matching, spectral matching; and the
unchanged input). Prints per method and seed how many transfers each classifier and feature family
names the target, and ``lowest``: the three families at once.

    .venv/bin/python experiments/other_classifiers.py -o out/real-takes [-o MORE ...] [--protocol split] \\
        [--seeds 0,1,2] [--recipe recipes/real-takes.toml] [KEY=VALUE ...]

Run it after ``experiments/real_takes.py`` with the same ``-o`` (each, when its folds ran in several
processes), protocol, seeds, recipe and overrides; it trains nothing (a fold without the model is
named and stops it).
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np

from facts.datasets.store import open_dataset
from facts.devkit.cli_runs import add_work_folders, run_facts, run_tag, work_folds
from facts.evaluation.judges import FAMILIES, SCALE_FLOOR, features
from facts.export.backends import open_generator
from facts.export.transfer import model_columns, style_code
from facts.statistics.fit import read_statistics
from facts.statistics.methods import transfer_by_statistics
from facts.toolkit.curve_resample import resample_values
from facts.toolkit.formats import read_clip
from facts.toolkit.frame_grid import needs_resampling
from facts.toolkit.manifest import read_manifest

HERE = Path(__file__).resolve().parent.parent
RECIPE = HERE / "recipes" / "real-takes.toml"
CLASSIFIERS = ("neighbours", "centroid", "naive_bayes")
STATISTICS = {"offset": "mean offset", "moments": "moment matching", "spectral": "spectral matching"}
NEIGHBOURS = 15
_VARIANCE_FLOOR = 0.1  # in standardised units: a feature still in one emotion's windows cannot decide alone


class Classifiers:
    """The three classifiers of one feature family, fitted on training windows ``x [W, F]`` labelled ``y [W]``."""

    def __init__(self, x: np.ndarray, y: np.ndarray, n_labels: int) -> None:
        sd = x.std(0)
        self.mean, self.sd = x.mean(0), np.maximum(sd, SCALE_FLOOR * max(float(np.median(sd)), 1e-12))
        self.x, self.y, self.n = (x - self.mean) / self.sd, y, n_labels
        self.centres = np.stack([self.x[y == k].mean(0) for k in range(n_labels)])
        self.var = np.stack([self.x[y == k].var(0) + _VARIANCE_FLOOR for k in range(n_labels)])

    def judge(self, windows: np.ndarray) -> dict[str, int]:
        """Each classifier's label index for a take's windows ``[W, F]``."""
        z = (windows - self.mean) / self.sd
        near = np.argsort(((z[:, None] - self.x[None]) ** 2).sum(-1), 1)[:, :NEIGHBOURS]
        votes = sum(np.bincount(self.y[row], minlength=self.n) for row in near)
        nearest = ((z[:, None] - self.centres[None]) ** 2).sum(-1).argmin(1)
        loglik = -0.5 * (((z[:, None] - self.centres[None]) ** 2) / self.var[None] + np.log(self.var[None])).sum(-1)
        return {"neighbours": int(np.argmax(votes)), "centroid": int(np.argmax(np.bincount(nearest, minlength=self.n))),
                "naive_bayes": int(np.argmax(loglik.sum(0)))}


def takes(manifest: Path, controls: list[str], fps: float) -> list[tuple[str, np.ndarray]]:
    """``(emotion, frames [T, N])`` of each take of ``manifest``, in ``controls``' order at ``fps``."""
    out = []
    for row in read_manifest(manifest).rows:
        clip = read_clip(row.animation)
        x = np.asarray(clip.values[:, model_columns(clip, controls)], np.float64)
        out.append((row.styles["emotion"], resample_values(x, clip, fps) if needs_resampling(clip.fps, fps) else x))
    return out


def judge_fold(fold: Path, seeds: list[int], tag: str, counts: dict[tuple[str, int | None], Counter]) -> None:
    """Add ``fold``'s transfers, judged, to ``counts`` (method, seed or None for the statistics) -> tallies."""
    store = open_dataset(fold / "ds")
    controls, fps = list(store.control_names), float(store.fps)
    stats_path = fold / "statistics.json"
    if not stats_path.is_file():
        run_facts(["fit-statistics", str(fold / "ds"), "-o", str(stats_path)], fold / "log.txt")
    stats = read_statistics(stats_path)
    train, held = takes(fold / "train.csv", controls, fps), takes(fold / "held-out.csv", controls, fps)
    labels = sorted({e for e, _ in train})
    judges = {}
    for family in FAMILIES:
        windows = [(labels.index(e), features(x, fps, family)) for e, x in train]
        judges[family] = Classifiers(np.concatenate([w for _, w in windows]),
                                     np.concatenate([np.full(len(w), k) for k, w in windows]), len(labels))

    def tally(key: tuple[str, int | None], y: np.ndarray, target: str) -> None:
        right = Counter()
        for family, judge in judges.items():
            for name, k in judge.judge(features(np.asarray(y, np.float64), fps, family)).items():
                counts[key][f"{family} {name}"] += labels[k] == target
                right[name] += labels[k] == target
        for name in CLASSIFIERS:
            counts[key][f"lowest {name}"] += right[name] == len(FAMILIES)
        counts[key]["n"] += 1

    models = {}
    for seed in seeds:
        onnx = fold / f"seed{seed}" / tag / "g.v1.onnx"
        if not onnx.is_file():
            raise SystemExit(f"{onnx}: no model; run experiments/real_takes.py with the same -o, seeds, recipe "
                             "and overrides first")
        models[seed] = open_generator(onnx)
    for source, x in held:
        for target in (e for e in labels if e != source):
            for seed, gen in models.items():
                code = style_code(gen, {"emotion": target}, {"emotion": source})
                tally(("G", seed), gen.run(x[None].astype(np.float32), code[None])[0], target)
            tally(("unchanged", None), x, target)
            for method in STATISTICS:
                tally((method, None), transfer_by_statistics(x, stats, {"emotion": source}, {"emotion": target},
                                                             method), target)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_work_folders(ap)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--recipe", type=Path, default=RECIPE)
    ap.add_argument("overrides", nargs="*", help="the KEY=VALUE overrides real_takes.py was given")
    args = ap.parse_args()
    tag = run_tag(args.recipe, args.overrides)
    folds = work_folds(args)
    seeds = [int(s) for s in args.seeds.split(",")]
    counts: dict[tuple[str, int | None], Counter] = {}
    for fold in folds:
        for key in [("G", s) for s in seeds] + [(m, None) for m in ("unchanged", *STATISTICS)]:
            counts.setdefault(key, Counter())
        judge_fold(fold, seeds, tag, counts)
    columns = [f"{family} {name}" for family in (*FAMILIES, "lowest") for name in CLASSIFIERS]
    print(f"{args.protocol}: {len(folds)} folds; recipe {args.recipe} {' '.join(args.overrides)} ({tag}); "
          "judged the target (the statistics do not depend on the seed)")
    print("| method | transfers | " + " | ".join(columns) + " |")
    print("| --- | ---: |" + " ---: |" * len(columns))
    for (method, seed), c in counts.items():
        name = f"G, seed {seed}" if method == "G" else STATISTICS.get(method, method)
        print(f"| {name} | {c['n']} | " + " | ".join(str(c[k]) for k in columns) + " |")


if __name__ == "__main__":
    main()
