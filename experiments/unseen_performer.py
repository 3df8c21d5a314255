"""A performer the training never saw: the statistics (with and without a reference take) and a model.

On a synthetic corpus (``facts synth``: actors x emotions, every sentence in every style, so the
true take of any transfer exists), each actor in turn is held out. The other actors' takes build a
dataset of the emotion axis only (``--styles emotion``, as a user's takes of several performers
would), its statistics (``facts fit-statistics``) and a model (``facts train stargan --config
RECIPE``, exported). The held-out actor's neutral take of the first sentence is their reference;
each of their other sentences is sent from neutral to every emotion and from every emotion to
neutral, by:

- the model (``--from`` the source emotion), without and with ``--reference``;
- the mean offset, moment matching and spectral matching, as ``facts transfer --method`` runs them,
  without and with ``--reference`` (the performer's own neutral take).

Judged by the levels, dynamics and spectrum judges (:mod:`facts.evaluation.judges`) fitted on the training
actors, each actor's features taken relative to their own neutral takes, and the held-out actor's
outputs relative to their reference take (as a judge normalised by that performer's real neutral
take); measured against the true take in the target emotion (face error, frames matched through
the corpus's warps), and for content against the input (mouth-group correlation, lip closures kept,
jitter ratio: pooled over the transfers, and each transfer's averaged).

    .venv/bin/python experiments/unseen_performer.py [-o out/unseen] [--actors 4] [--sentences 8]
        [--seeds 0,1] [--recipe recipes/real-takes.toml] [KEY=VALUE ...]

Work folders are reused (finished stages are not run again; a model's folder is named for the
recipe and overrides, TAG); prints one table per seed and one over all seeds, and adds its rows
to ``results-TAG.json`` (those of earlier runs of other seeds or held-out actors stay).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from facts.devkit.cli_runs import merged_results, run_facts, run_tag, trained_export
from facts.evaluation.judges import FAMILIES, StatisticalJudge, reference_features
from facts.evaluation.metrics import closures_kept, jitter_abs, lip_gap_model, mae, mouth_correlation
from facts.evaluation.paired import read_paired_corpus
from facts.export.backends import open_generator
from facts.export.transfer import on_performer_run, style_code
from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
from facts.statistics.fit import read_statistics
from facts.statistics.methods import transfer_by_statistics
from facts.statistics.performer import Performer
from facts.synth.timewarp import corresponding_frames
from facts.toolkit.manifest import read_manifest, write_manifest
from facts.toolkit.rigs import mouth_indices

HERE = Path(__file__).resolve().parent.parent
RECIPE = HERE / "recipes" / "real-takes.toml"
EMOTIONS = "neutral,happy,sad,angry"
METHODS = ("model", "model+ref", "unchanged", "offset", "moments", "spectral", "offset+ref", "moments+ref",
           "spectral+ref")


def run_fold(corpus: Path, work: Path, actor: str, seed: int, recipe: Path, overrides: list[str], tag: str
             ) -> list[dict]:
    """Train on every actor but ``actor`` (the model in ``work / tag``); measure every transfer of
    ``actor``'s takes."""
    work.mkdir(parents=True, exist_ok=True)
    log = work / "log.txt"
    rows = read_manifest(corpus / "manifest.csv").rows
    train = [{"take": r.take, "animation": str(r.animation), "emotion": r.styles["emotion"], "split": "train"}
             for r in rows if r.styles["actor"] != actor]
    write_manifest(work / "train.csv", train)
    ds, stats_path = work / "ds", work / "stats.json"
    if not (ds / "meta.json").is_file():
        run_facts(["build-dataset", str(work / "train.csv"), "-o", str(ds), "--styles", "emotion", "--force"], log)
    if not stats_path.is_file():
        run_facts(["fit-statistics", str(ds), "-o", str(stats_path)], log)
    onnx = trained_export(ds, work / tag, recipe, seed, overrides, log)
    gen, stats = open_generator(onnx), read_statistics(stats_path)
    pc = read_paired_corpus(corpus / "manifest.csv")
    axes = dict(pc.axes)
    a_actor, a_emotion = [n for n, _ in pc.axes].index("actor"), [n for n, _ in pc.axes].index("emotion")
    label = lambda t, a: pc.axes[a][1][t.style[a]]  # noqa: E731
    mesh_gap = lip_gap_model(BlendshapeMesh.load(default_mesh_dir()), pc.names)
    mouth = mouth_indices("arkit", pc.names)
    fps = stats.fps
    # Judges of the training actors, each relative to their own neutral takes.
    judges = {}
    training = [t for t in pc.takes if label(t, a_actor) != actor]
    for family in FAMILIES:
        own = {p: reference_features([t.values for t in training if label(t, a_actor) == p
                                      and label(t, a_emotion) == "neutral"], fps, family)
               for p in {label(t, a_actor) for t in training}}
        judges[family] = StatisticalJudge.fit([(t.style[a_emotion], t.values) for t in training],
                                              axes["emotion"], fps, family,
                                              [own[label(t, a_actor)] for t in training])
    mine = [t for t in pc.takes if label(t, a_actor) == actor]
    groups = sorted({t.group for t in mine})
    ref = next(t for t in mine if t.group == groups[0] and label(t, a_emotion) == "neutral")
    ref_feats = {f: reference_features([ref.values], fps, f) for f in FAMILIES}
    performer = Performer.of(stats, ref.values, {"emotion": "neutral"})
    out = []
    for group in groups[1:]:
        takes = {label(t, a_emotion): t for t in mine if t.group == group}
        pairs = [("neutral", e) for e in axes["emotion"] if e != "neutral"]
        pairs += [(e, "neutral") for e in axes["emotion"] if e != "neutral"]
        for src, tgt in pairs:
            x = np.asarray(takes[src].values, np.float64)
            truth = np.asarray(takes[tgt].values, np.float64)[corresponding_frames(takes[src].warp, takes[tgt].warp)]
            code = style_code(gen, {"emotion": tgt}, {"emotion": src})
            outputs = {"model": gen.run(x[None].astype(np.float32), code[None])[0],
                       "model+ref": on_performer_run(gen, code, performer, {"emotion": src}, {"emotion": tgt})(x),
                       "unchanged": x}
            for m in ("offset", "moments", "spectral"):
                outputs[m] = transfer_by_statistics(x, stats, {"emotion": src}, {"emotion": tgt}, m)
                outputs[m + "+ref"] = transfer_by_statistics(x, stats, {"emotion": src}, {"emotion": tgt}, m,
                                                             reference=ref.values,
                                                             reference_style={"emotion": "neutral"})
            for method, y in outputs.items():
                y = np.asarray(y, np.float64)
                kept, closed = closures_kept(mesh_gap.gap(x), mesh_gap.gap(y))
                row = {"fold": actor, "group": group, "source": src, "target": tgt, "method": method,
                       "face_error": mae(y, truth), "mouth_corr": mouth_correlation(x, y, mouth),
                       "kept": kept, "closed": closed, "jitter": jitter_abs(y), "jitter_in": jitter_abs(x)}
                for family, judge in judges.items():
                    row[family] = judge.judge(y, ref_feats[family]) == tgt
                out.append(row)
    return out


def table(rows: list[dict]) -> list[str]:
    """Markdown table: per method, transfers judged the target by each judge and the content figures."""
    lines = ["| method | judged target: " + " | ".join(FAMILIES) + " | face error to the truth | mouth corr. | "
             "lip closures kept | jitter ratio | jitter ratio per transfer |",
             "| --- |" + " ---: |" * (len(FAMILIES) + 5)]
    for method in METHODS:
        got = [r for r in rows if r["method"] == method]
        if not got:
            continue
        n = len(got)
        mouth = [r["mouth_corr"] for r in got if r["mouth_corr"] is not None]
        judged = " | ".join(f"{sum(r[f] for r in got)}/{n}" for f in FAMILIES)
        lines.append(f"| {method} | {judged} | "
                     f"{np.mean([r['face_error'] for r in got]):.4f} | {np.mean(mouth):.3f} | "
                     f"{sum(r['kept'] for r in got) / max(1, sum(r['closed'] for r in got)):.3f} | "
                     f"{sum(r['jitter'] for r in got) / sum(r['jitter_in'] for r in got):.3f} | "
                     f"{np.mean([r['jitter'] / r['jitter_in'] for r in got if r['jitter_in'] > 0]):.3f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-o", "--out", type=Path, default=Path("out/unseen"))
    ap.add_argument("--actors", type=int, default=4)
    ap.add_argument("--sentences", type=int, default=8)
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--folds", default="all", help="actors to hold out, comma separated (default all)")
    ap.add_argument("--recipe", type=Path, default=RECIPE)
    ap.add_argument("overrides", nargs="*", help="KEY=VALUE for facts train stargan")
    args = ap.parse_args()
    tag = run_tag(args.recipe, args.overrides)
    everything = []
    for seed in (int(s) for s in args.seeds.split(",")):
        root = args.out / f"seed{seed}"
        corpus = root / "corpus"
        root.mkdir(parents=True, exist_ok=True)
        if not (corpus / "manifest.csv").is_file():
            run_facts(["synth", "-o", str(corpus), "--actors", str(args.actors), "--emotions", EMOTIONS,
                   "--sentences", str(args.sentences), "--seed", str(seed)], root / "log.txt")
        actors = sorted({r.styles["actor"] for r in read_manifest(corpus / "manifest.csv").rows})
        folds = actors if args.folds == "all" else args.folds.split(",")
        rows = []
        for actor in folds:
            rows += run_fold(corpus, root / f"without-{actor}", actor, seed, args.recipe, args.overrides, tag)
        print(f"\nseed {seed} ({len(folds)} actors held out in turn, {len(rows) // len(METHODS)} transfers):")
        print("\n".join(table(rows)))
        everything += [{**r, "seed": seed} for r in rows]
    print(f"\nall seeds ({len(everything) // len(METHODS)} transfers):")
    print("\n".join(table(everything)))
    path = args.out / f"results-{tag}.json"
    ran = {(r["seed"], r["fold"]) for r in everything}

    def merge(old: dict | None) -> dict:
        kept = [r for r in (old or {}).get("rows", []) if (r["seed"], r["fold"]) not in ran]
        return {"recipe": str(args.recipe), "overrides": args.overrides, "rows": kept + everything}
    rows = merged_results(path, merge)["rows"]
    print(f"\nwrote {path} ({len(rows) // len(METHODS)} transfers: this run's, and earlier runs' of other seeds "
          "or folds)")


if __name__ == "__main__":
    main()
