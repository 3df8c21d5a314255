"""The shipped training recipe (``recipes/*.toml``) on a synthetic paired corpus, several seeds.

For each seed: ``facts synth`` (default 10 minutes, 3 actors x 3 emotions), ``facts align
--source textgrid``, ``facts build-dataset`` (whole sentences held out), then ``facts train
viseme|style-classifier|stargan --config recipes/...``, and ``facts evaluate`` of the final
generator on the held-out sentences. Also measured per seed: V's style invariance (agreement
of V's top visemes on the true paired takes of two styles, frame-matched through the stored
warps; the audio labels' own agreement beside it), since the viseme term can only keep what
V reads the same under every style.

Prints one table: the model beside the unchanged input and every baseline ``facts evaluate``
reports (mean, and the spread min..max over seeds), the ratio of the model's paired error to
the better baseline, the same error of the ideal transfer (the corpus's renderer run for the
target style with the source take's motion plan: how far a realistic output can go), and the
time (wall and CPU seconds of this process, with the load average, since the machine may be
shared). ``--stargan-recipe recipes/stargan-paper.toml``
gives the same table for the paper's settings.

    .venv/bin/python experiments/recipe.py [-o out/bench-recipe] [--seeds 0,1,2] [--minutes 10]
        [--stargan-recipe PATH] [--set KEY=VALUE ...] [--reuse] [--tag NAME]
    .venv/bin/python experiments/recipe.py --merge out/b0 out/b1 out/b2   (one table from runs made apart)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from facts.commands._pipeline import RECIPES, Sizes, cli, make_dataset
from facts.devkit.paired import control_groups, error_table, ideal_transfer, transfers, viseme_invariance


def ideal_error(root: Path) -> dict[str, Any] | None:
    """Paired error of the ideal transfer on the held-out takes (``experiments/stargan_ceiling.py``): the
    target style rendered by the corpus's own renderer with the source take's motion plan, i.e. a
    perfect transfer that keeps the performance's blinks, glances and brow choices. It says how far
    a realistic output can go on this corpus; None without the seed's corpus."""
    if not (root / "corpus" / "corpus.json").is_file():
        return None
    from facts.datasets.store import open_dataset
    from facts.evaluation.baselines import StyleStats
    from facts.evaluation.paired import Pairs

    store = open_dataset(root / "dataset")
    items = transfers(store, Pairs(store), "val")
    axis_names = [n for n, _ in store.style_axes]
    tables = error_table(items, ideal_transfer(root / "corpus", store, StyleStats.from_store(store)),
                         control_groups(store), axis_names)
    return {"face": tables["all"]["face"], "mouth": tables["all"]["mouth"],
            "face_by_axis": {a: tables[a]["face"] for a in axis_names if a in tables}}


def _train(model: str, data: Path, run: Path, recipe: Path, seed: int, extra: list[str], log: list) -> Path:
    cli(["train", model, "--data", str(data), "--run", str(run), "--config", str(recipe), f"seed={seed}",
         "device=cpu", "log.tensorboard=false", *extra], log)
    return run / ("final.safetensors" if model == "stargan" else "best.safetensors")


def run_seed(root: Path, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    """Corpus, V, E, G and the evaluation for one seed; returns the figures."""
    sizes = Sizes(sentences=None, minutes=args.minutes, actors=args.actors, emotions=tuple(args.emotions.split(",")),
                  holdout_sentences=args.holdout, hidden=0, blocks=0, batch=0, viseme_steps=0, style_steps=0,
                  stargan_steps=0, val_windows=0)
    log: list[tuple[str, float]] = []
    t0, c0 = time.perf_counter(), time.process_time()
    data = root / "dataset"
    if not (args.reuse and (data / "meta.json").is_file()):
        make_dataset(root, sizes, seed, log)
    t1, c1 = time.perf_counter(), time.process_time()
    runs = root / "runs"
    v_ckpt, e_ckpt = runs / "viseme" / "best.safetensors", runs / "style" / "best.safetensors"
    if not (args.reuse and v_ckpt.is_file() and e_ckpt.is_file()):
        for name in ("viseme", "style"):
            if (runs / name).exists():
                import shutil

                shutil.rmtree(runs / name)
        _train("viseme", data, runs / "viseme", Path(args.viseme_recipe), seed, [], log)
        _train("style-classifier", data, runs / "style", Path(args.style_recipe), seed, [], log)
    g_name = "stargan-" + Path(args.stargan_recipe).stem + (f"-{args.tag}" if args.tag else "")
    if (runs / g_name).exists():
        import shutil

        shutil.rmtree(runs / g_name)
    g_ckpt = _train("stargan", data, runs / g_name, Path(args.stargan_recipe), seed,
                    [f"viseme_checkpoint={v_ckpt}", f"style_checkpoint={e_ckpt}", *args.set], log)
    t2, c2 = time.perf_counter(), time.process_time()
    report = root / "reports" / g_name
    cli(["evaluate", str(g_ckpt), str(data), "-o", str(report), "--no-pictures"], log)
    metrics = json.loads((report / "metrics.json").read_text(encoding="utf-8"))
    return {"seed": seed, "metrics": metrics, "invariance": viseme_invariance(data, v_ckpt), "ideal": ideal_error(root),
            "data_s": t1 - t0, "train_wall_s": t2 - t1, "train_cpu_s": c2 - c1, "data_cpu_s": c1 - c0,
            "load": os.getloadavg(), "stages": log}


def _stat(values: list[float | None], fmt: str) -> str:
    v = [x for x in values if x is not None]
    if not v:
        return "-"
    m = fmt.format(float(np.mean(v)))
    return m if len(v) == 1 else f"{m} ({fmt.format(min(v))}..{fmt.format(max(v))})"


def table(results: list[dict[str, Any]]) -> list[str]:
    """The Markdown table of :func:`run_seed` results (mean and min..max over seeds)."""
    first = results[0]["metrics"]
    axes = list((first["transferred"].get("style_acc_per_axis") or {}).keys())
    baselines = [k for k in (first.get("paired") or {}) if k not in ("pairs", "model")]
    parts = [k for k in ((first.get("paired") or {}).get("model") or {"face": 0, "mouth": 0}) if k != "face_by_axis"]
    cols = [f"E acc. {a}" for a in axes] + ["V(G(x)) vs V(x)", "bilabial closure", "jitter ratio",
                                            *(f"paired {p} err." for p in parts)]
    lines = ["| | " + " | ".join(cols) + " |", "| --- |" + " ---: |" * len(cols)]

    def block(r: dict[str, Any], key: str) -> dict[str, Any]:
        m = r["metrics"]
        return m["transferred"] if key == "model" else (m.get("baselines") or {}).get(key) or {}

    def row(label: str, key: str) -> str:
        cells = [_stat([(block(r, key).get("style_acc_per_axis") or {}).get(a) for r in results], "{:.3f}")
                 for a in axes]
        cells += [_stat([block(r, key).get(k) for r in results], "{:.3f}")
                  for k in ("viseme_agreement", "bilabial_closure", "jitter_ratio")]
        cells += [_stat([((r["metrics"].get("paired") or {}).get(key) or {}).get(part) for r in results], "{:.4f}")
                  for part in parts]
        return f"| {label} | " + " | ".join(cells) + " |"

    lines.append(row("model", "model"))
    for b in baselines:
        lines.append(row(b.replace("_", " "), b))
    paired = [r["metrics"].get("paired") or {} for r in results]
    best = [min(p[b]["face"] for b in baselines if b != "unchanged" and p.get(b, {}).get("face") is not None)
            for p in paired]
    ratios = [p["model"]["face"] / b for p, b in zip(paired, best)]
    lines += ["", f"model paired face error / better unpaired baseline: {_stat(ratios, '{:.3f}')} (target <= 0.8)"]
    for axis in axes:
        by = [((r["metrics"].get("paired") or {}).get(k) or {}).get("face_by_axis", {}).get(axis)
              for r in results for k in ("model", "moment_matching")]
        if all(v is not None for v in by):
            lines.append(f"  {axis} changed: model / moment matching "
                         f"{_stat([m / b for m, b in zip(by[::2], by[1::2])], '{:.3f}')}")
    ideal = [r.get("ideal") for r in results]
    if all(ideal):
        lines.append("ideal transfer (the target style rendered with the source's motion plan): paired face err. "
                     f"{_stat([i['face'] for i in ideal], '{:.4f}')}, mouth "
                     f"{_stat([i['mouth'] for i in ideal], '{:.4f}')}; / better unpaired baseline "
                     f"{_stat([i['face'] / b for i, b in zip(ideal, best)], '{:.3f}')}")
    inv = [r["invariance"] for r in results]
    lines.append("V on true paired takes of two styles (held out): top-viseme agreement "
                 f"{_stat([i['v_pair_agreement'] for i in inv], '{:.3f}')}, audio labels' agreement "
                 f"{_stat([i['label_pair_agreement'] for i in inv], '{:.3f}')}, V frame accuracy "
                 f"{_stat([i['v_frame_acc'] for i in inv], '{:.3f}')}"
                 + ("" if any("v_disagree_near_change" not in i for i in inv) else
                    "; of V's disagreements where the labels agree, within 2 frames of a viseme change: "
                    f"{_stat([i['v_disagree_near_change'] for i in inv], '{:.3f}')}"))
    lines.append(f"training V+E+G: wall {_stat([r['train_wall_s'] for r in results], '{:.0f}')} s, "
                 f"CPU {_stat([r['train_cpu_s'] for r in results], '{:.0f}')} s per seed; corpus+dataset "
                 f"{_stat([r['data_s'] for r in results], '{:.0f}')} s; 1-min load average at the end "
                 f"{_stat([r['load'][0] for r in results], '{:.1f}')}")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", type=Path, default=Path("out/bench-recipe"), help="work folder")
    ap.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (corpus, split and training)")
    ap.add_argument("--minutes", type=float, default=10.0, help="corpus length in minutes (default 10)")
    ap.add_argument("--actors", type=int, default=3)
    ap.add_argument("--emotions", default="neutral,happy,sad")
    ap.add_argument("--holdout", type=float, default=0.2, help="share of sentences held out (default 0.2)")
    ap.add_argument("--viseme-recipe", default=str(RECIPES / "viseme.toml"))
    ap.add_argument("--style-recipe", default=str(RECIPES / "style.toml"))
    ap.add_argument("--stargan-recipe", default=str(RECIPES / "stargan.toml"))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="extra StarGAN override")
    ap.add_argument("--tag", default="", help="suffix of the generator's run and report folders (keeps earlier ones)")
    ap.add_argument("--reuse", action="store_true", help="keep each seed's dataset, V and E when present")
    ap.add_argument("--merge", nargs="+", type=Path, metavar="DIR", help="print one table from earlier -o folders")
    args = ap.parse_args()
    if args.merge:
        merged = [r for d in args.merge for r in json.loads((d / "bench-recipe.json").read_text(encoding="utf-8"))]
        seeds = ", ".join(str(r["seed"]) for r in merged)
        print(f"{len(merged)} seeds ({seeds}) from {', '.join(map(str, args.merge))}")
        print("\n".join(table(merged)))
        return 0
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    results = []
    for seed in seeds:
        results.append(run_seed((args.out / f"seed{seed}").resolve(), seed, args))
        (args.out / "bench-recipe.json").write_text(json.dumps(results, indent=1, default=str) + "\n", encoding="utf-8")
    title = (f"Recipe {Path(args.stargan_recipe).name} (V {Path(args.viseme_recipe).name}, E "
             f"{Path(args.style_recipe).name}) on {args.minutes:g} min, {args.actors} actors x {args.emotions}, "
             f"seeds {','.join(map(str, seeds))}; {results[0]['metrics'].get('transfers')} transfers of "
             f"{results[0]['metrics'].get('takes')} held-out takes per seed")
    head = [title, ""]
    lines = head + table(results)
    (args.out / "bench-recipe.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n" + "\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
