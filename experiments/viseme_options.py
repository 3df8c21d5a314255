"""V's style invariance, option by option: train the viseme classifier with each variant, several seeds.

For each seed, the corpus and dataset of ``experiments/recipe.py`` (10-minute synthetic corpus,
3 actors x neutral/happy/sad, whole sentences held out; reused when ``DATA/seed<N>/dataset``
exists, so ``-d out/bench-recipe`` measures on the recipe bench's own data), then ``facts train
viseme --config recipes/viseme.toml`` once per variant (``NAME:KEY=VALUE,KEY=VALUE``; the
variant ``recipe`` overrides nothing). Each V is measured on the held-out takes by
:func:`facts.devkit.paired.viseme_invariance`: agreement of V's top viseme on the true paired takes of
two styles (frame-matched through the stored warps), beside the audio labels' own agreement on
the same frames, and V's frame accuracy against the audio labels. The figures that matter are
the agreement and the gap to the labels' agreement, at a frame accuracy that does not drop;
the table also gives the share of V's disagreements (where the labels agree) that lie within 2
frames of a change of viseme, i.e. how much of the gap is timing at the boundaries.

    .venv/bin/python experiments/viseme_options.py [-d out/bench-recipe] [--seeds 0,1,2] \\
        [--variant smooth:loss.viseme_smoothing=0.2 --variant look:net.viseme_lookahead=4 ...]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from facts.commands._pipeline import RECIPES, Sizes, cli, make_dataset
from facts.devkit.paired import viseme_invariance


def _variant(text: str) -> tuple[str, list[str]]:
    name, _, rest = text.partition(":")
    return name, [kv for kv in rest.split(",") if kv.strip()]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-d", "--data", type=Path, default=Path("out/bench-recipe"),
                    help="folder of seed<N>/dataset (built there when missing)")
    ap.add_argument("-o", "--out", type=Path, default=Path("out/bench-viseme"), help="work folder for the V runs")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--minutes", type=float, default=10.0, help="corpus length when a dataset must be built")
    ap.add_argument("--recipe", default=str(RECIPES / "viseme.toml"))
    ap.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                    help="a V variant (repeatable); 'recipe' (the recipe file alone) is always measured first")
    args = ap.parse_args()
    variants = [("recipe", [])] + [_variant(v) for v in args.variant]
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    sizes = Sizes(sentences=None, minutes=args.minutes, actors=3, emotions=("neutral", "happy", "sad"),
                  holdout_sentences=0.2, hidden=0, blocks=0, batch=0, viseme_steps=0, style_steps=0,
                  stargan_steps=0, val_windows=0)
    results: dict[str, list[dict[str, float]]] = {name: [] for name, _ in variants}
    for seed in seeds:
        root = (args.data / f"seed{seed}").resolve()
        data = root / "dataset"
        if not (data / "meta.json").is_file():
            make_dataset(root, sizes, seed)
        for name, overrides in variants:
            run = (args.out / f"seed{seed}" / name).resolve()
            if run.exists():
                shutil.rmtree(run)
            t = time.perf_counter()
            cli(["train", "viseme", "--data", str(data), "--run", str(run), "--config", args.recipe, f"seed={seed}",
                 "device=cpu", "log.tensorboard=false", *overrides])
            inv = viseme_invariance(data, run / "best.safetensors")
            inv["train_s"] = time.perf_counter() - t
            results[name].append(inv)
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "bench-viseme.json").write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")

    def stat(values: list[float]) -> str:
        m = f"{np.mean(values):.3f}"
        return m if len(values) == 1 else f"{m} ({min(values):.3f}..{max(values):.3f})"

    lines = [f"V variants on {args.recipe}, seeds {args.seeds} (held-out takes; mean (min..max) over seeds)", "",
             "| variant | overrides | V pair agreement | audio labels' agreement | gap | V frame acc. | "
             "disagreements within 2 frames of a viseme change | train s |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, overrides in variants:
        rs = results[name]
        gap = [r["label_pair_agreement"] - r["v_pair_agreement"] for r in rs]
        lines.append(f"| {name} | {' '.join(overrides) or '-'} | {stat([r['v_pair_agreement'] for r in rs])} | "
                     f"{stat([r['label_pair_agreement'] for r in rs])} | {stat(gap)} | "
                     f"{stat([r['v_frame_acc'] for r in rs])} | {stat([r['v_disagree_near_change'] for r in rs])} | "
                     f"{np.mean([r['train_s'] for r in rs]):.0f} |")
    (args.out / "bench-viseme.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n" + "\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
