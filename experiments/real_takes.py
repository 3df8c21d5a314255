"""Real takes without audio: a trained model beside the statistics, on held-out takes, by every judge.

For each fold and seed, through the real CLI, in a work folder:

1. the takes of ``--data`` (a manifest with an ``emotion`` column) are split by ``--protocol``:
   ``split`` (fold ``k`` holds out the ``k``-th take of each emotion with several takes; an
   emotion with a single take has 30% of it cut off and held out, the end for even ``k``, the
   start for odd ``k``), as a user's four held-out takes would be; or ``loto`` (leave one take
   out: each take alone in turn, a single-take emotion's two 30% ends each in turn);
2. ``facts build-dataset`` of the training takes; ``facts fit-statistics``; the judge E
   (``facts train style-classifier``, another seed than G's, final checkpoint);
3. G: ``facts train stargan --config RECIPE seed=S``, exported with ``facts export-onnx``;
4. ``facts evaluate G DATASET --takes HELD_OUT``: every held-out take sent to every other emotion,
   measured for the model and for the statistics as ``facts transfer --method`` runs them (mean
   offset, moment matching, spectral matching; and the unchanged input), each judged by E and by
   the levels, dynamics and spectrum judges fitted on the training takes, with lip closures kept,
   mouth-group correlation and jitter ratio.

Prints, per seed and summed over seeds, how many transfers each judge names the target emotion
for each method, and the content figures; adds them to ``results-PROTOCOL-TAG.json`` (earlier runs'
fold-seeds stay). Work folders are reused:
finished stages are not run again (``--fresh`` starts over).

    .venv/bin/python experiments/real_takes.py --data TAKES [-o out/real-takes] \\
        [--recipe recipes/real-emotion.toml] [--protocol split --folds 0,1] [--seeds 0,1,2] [KEY=VALUE ...]

``TAKES`` is a folder holding ``manifest.csv`` (take, animation, emotion); the overrides after
the options go to ``facts train stargan`` (e.g. ``loss.lambda_cls=5``) and name the run.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from facts.devkit.cli_runs import merged_results, run_facts, run_tag, trained_export
from facts.evaluation.runner import JUDGES
from facts.toolkit.formats import read_clip, write_clip
from facts.toolkit.manifest import read_manifest, write_manifest

HERE = Path(__file__).resolve().parent.parent
RECIPE = HERE / "recipes" / "real-emotion.toml"
JUDGE_RUN = ["net.hidden=48", "net.enc_blocks=1", "net.dec_blocks=1", "optim.lr=1e-3", "steps=800",
             "val.every=0", "ckpt.every=800", "log.every=200", "threads=1"]
HELD_OUT_SHARE = 0.3
METHODS = ("model", "unchanged", "mean_shift", "moment_matching", "spectral_matching")


def folds(data: Path, protocol: str) -> list[str]:
    """The fold names of ``protocol`` for the takes of ``data``."""
    rows = read_manifest(data / "manifest.csv").rows
    if protocol == "split":
        return ["0", "1"]
    by: dict[str, list] = {}
    for r in rows:
        by.setdefault(r.styles["emotion"], []).append(r.take)
    out = []
    for takes in by.values():
        out += [f"{t}" for t in takes] if len(takes) > 1 else [f"{takes[0]}@end", f"{takes[0]}@start"]
    return out


def make_fold(data: Path, work: Path, protocol: str, fold: str) -> tuple[Path, Path]:
    """The training and held-out manifests of ``fold`` (cut pieces of single-take emotions written as .npz)."""
    manifest = read_manifest(data / "manifest.csv")
    by: dict[str, list] = {}
    for row in manifest.rows:
        if "emotion" not in row.styles:
            raise SystemExit(f"{manifest.path}: line {row.line}: no emotion column")
        by.setdefault(row.styles["emotion"], []).append(row)
    work.mkdir(parents=True, exist_ok=True)
    train, held = [], []
    for emotion, takes in sorted(by.items()):
        if len(takes) > 1:
            for i, row in enumerate(takes):
                out = (i == int(fold) % len(takes)) if protocol == "split" else (row.take == fold)
                (held if out else train).append({"take": row.take, "animation": str(row.animation),
                                                 "emotion": emotion, "split": "train"})
            continue
        row = takes[0]
        whole = protocol == "loto" and not fold.startswith(row.take + "@")
        if whole:
            train.append({"take": row.take, "animation": str(row.animation), "emotion": emotion, "split": "train"})
            continue
        end = fold.endswith("@end") if protocol == "loto" else int(fold) % 2 == 0
        clip = read_clip(row.animation)
        n = clip.n_frames
        cut = round(n * (1 - HELD_OUT_SHARE)) if end else round(n * HELD_OUT_SHARE)
        parts = {"train": slice(0, cut) if end else slice(cut, n), "held": slice(cut, n) if end else slice(0, cut)}
        for which, part in parts.items():
            path = work / f"{row.take}-{which}.npz"
            write_clip(clip.replace(values=clip.values[part], extras={}), path)
            (held if which == "held" else train).append({"take": f"{row.take}-{which}", "animation": str(path),
                                                         "emotion": emotion, "split": "train"})
    write_manifest(work / "train.csv", train)
    write_manifest(work / "held-out.csv", held)
    return work / "train.csv", work / "held-out.csv"


def run_fold(data: Path, work: Path, protocol: str, fold: str, seed: int, recipe: Path, overrides: list[str],
             tag: str) -> dict:
    """One fold and seed: dataset, statistics, E, G, and ``facts evaluate`` of the held-out takes."""
    fold_dir = work / protocol / fold.replace("@", "-")
    log = fold_dir / "log.txt"
    done = fold_dir / f"seed{seed}" / tag / "report" / "metrics.json"
    if done.is_file():
        return json.loads(done.read_text())
    train, held = make_fold(data, fold_dir, protocol, fold)
    ds = fold_dir / "ds"
    if not (ds / "meta.json").is_file():
        run_facts(["build-dataset", str(train), "-o", str(ds), "--styles", "emotion", "--rig", "arkit", "--force"], log)
    e = fold_dir / f"seed{seed}" / "e" / "final.safetensors"
    if not e.is_file():
        run_facts(["train", "style-classifier", "--data", str(ds), "--run", str(e.parent), f"seed={1000 + seed}",
                   *JUDGE_RUN], log)
    run = fold_dir / f"seed{seed}" / tag
    onnx = trained_export(ds, run, recipe, seed, overrides, log)
    run_facts(["evaluate", str(onnx), str(ds), "--takes", str(held), "--style-classifier", str(e), "--no-pictures",
               "-o", str(run / "report")], log)
    return json.loads(done.read_text())


def counts(metrics: dict) -> dict[str, dict[str, float]]:
    """Per method: transfers judged the target by each judge, and the content figures."""
    n = metrics["transfers"]
    out = {}
    for method in METHODS:
        block = metrics["transferred"] if method == "model" else metrics["baselines"].get(method)
        if block is None:
            continue
        judged = block.get("judged_target") or {}
        out[method] = {**{j: round((judged.get(j) or 0.0) * n) for j in JUDGES}, "n": n,
                       "closures_kept": block.get("closures_kept"), "mouth_correlation": block.get("mouth_correlation"),
                       "mouth_correlation_moving": block.get("mouth_correlation_moving"),
                       "jitter_ratio": block.get("jitter_ratio"),
                       "jitter_ratio_per_transfer": block.get("jitter_ratio_per_transfer")}
    return out


def table(rows: dict[str, list[dict]]) -> list[str]:
    """Markdown table: per method, judged counts summed and content figures averaged over folds."""
    lines = ["| method | judged target: " + " | ".join(JUDGES) + " | lip closures kept | mouth corr. | the same, "
             "still outputs left out | jitter ratio | jitter ratio per transfer |",
             "| --- |" + " ---: |" * (len(JUDGES) + 5)]
    for method in METHODS:
        got = rows.get(method, [])
        if not got:
            continue
        n = sum(g["n"] for g in got)
        def mean(k: str) -> float:
            values = [g[k] for g in got if g.get(k) is not None]
            return sum(values) / len(values) if values else float("nan")

        judged = " | ".join(f"{sum(g[j] for g in got)}/{n}" for j in JUDGES)
        lines.append(f"| {method.replace('_', ' ')} | {judged} | {mean('closures_kept'):.3f} | "
                     f"{mean('mouth_correlation'):.3f} | {mean('mouth_correlation_moving'):.3f} | "
                     f"{mean('jitter_ratio'):.3f} | "
                     f"{mean('jitter_ratio_per_transfer'):.3f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True,
                    help="folder of takes with manifest.csv (take, animation, emotion)")
    ap.add_argument("-o", "--out", type=Path, default=Path("out/real-takes"))
    ap.add_argument("--recipe", type=Path, default=RECIPE)
    ap.add_argument("--protocol", choices=("split", "loto"), default="split")
    ap.add_argument("--folds", default="all", help="fold names, comma separated (default all)")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--fresh", action="store_true", help="start the work folder over")
    ap.add_argument("overrides", nargs="*", help="KEY=VALUE for facts train stargan")
    args = ap.parse_args()
    args.data = args.data.resolve()  # the fold manifests name its takes from another folder
    if args.fresh and args.out.exists():
        shutil.rmtree(args.out)
    names = folds(args.data, args.protocol) if args.folds == "all" else args.folds.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    tag = run_tag(args.recipe, args.overrides)
    results: dict[str, dict] = {}
    per_seed: dict[int, dict[str, list[dict]]] = {}
    for seed in seeds:
        for fold in names:
            c = counts(run_fold(args.data, args.out, args.protocol, fold, seed, args.recipe, args.overrides, tag))
            results[f"{fold}/seed{seed}"] = c
            for method, row in c.items():
                per_seed.setdefault(seed, {}).setdefault(method, []).append(row)
    print(f"{args.protocol}: folds {', '.join(names)}; recipe {args.recipe} {' '.join(args.overrides)} ({tag})")
    for seed, rows in per_seed.items():
        print(f"\nseed {seed}:")
        print("\n".join(table(rows)))
    total: dict[str, list[dict]] = {}
    for rows in per_seed.values():
        for method, r in rows.items():
            total.setdefault(method, []).extend(r)
    print(f"\nall seeds ({len(seeds)}):")
    print("\n".join(table(total)))
    out = args.out / f"results-{args.protocol}-{tag}.json"

    def merge(old: dict | None) -> dict:
        old = old or {}
        return {"protocol": args.protocol, "recipe": str(args.recipe), "overrides": args.overrides,
                "seeds": sorted({*old.get("seeds", ()), *seeds}), "folds": sorted({*old.get("folds", ()), *names}),
                "results": {**old.get("results", {}), **results}}
    merged = merged_results(out, merge)
    print(f"\nwrote {out} ({len(merged['results'])} fold-seeds, this run's and earlier runs' of other seeds or folds)")


if __name__ == "__main__":
    main()
