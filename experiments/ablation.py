"""The paper's Table 1 ablation on the synthetic paired corpus: none vs cosine vs viseme mouth loss.

Builds a corpus (``facts synth``), aligns it from its TextGrids, builds the dataset, trains the
viseme and style classifiers once, then one StarGAN per mouth loss with identical data, seeds,
sizes and steps, evaluates each final checkpoint with ``facts evaluate`` on the held-out
sentences (and again with a judge V that no arm trained against), and prints the Table 1
analogue with the captured data as the reference row. Every arm trains with
``recipes/stargan.toml`` at the sizes of ``ABLATION`` (only the mouth loss differs). With
several seeds (``--seeds 0,1,2``: corpus, split and training) each seed's table is printed,
then the mean and min..max of every cell over the seeds. The figures are from
short runs of small networks (see commands/_ablation.py for the columns).

    .venv/bin/python experiments/ablation.py [-o out/ablation] [--minutes 2] [--actors 2] [--steps 600]
        [--viseme-steps 1000] [--seeds 0,1,2] [--set KEY=VALUE ...]

``--set`` changes every arm's G recipe alike (for example ``--set loss.lambda_id=0``: the arms
with a free trunk), recorded in the title and in each seed's ``ablation.json``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

from facts.commands._ablation import mean_table_lines, run_ablation, table_lines
from facts.commands._pipeline import ABLATION
from facts.toolkit.atomic import atomic_file


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", type=Path, default=Path("out/ablation"), help="work folder (replaced)")
    ap.add_argument("--minutes", type=float, default=ABLATION.minutes, help="corpus length in minutes")
    ap.add_argument("--actors", type=int, default=ABLATION.actors, help="synthetic actors")
    ap.add_argument("--steps", type=int, default=ABLATION.stargan_steps, help="StarGAN steps per arm")
    ap.add_argument("--viseme-steps", type=int, default=ABLATION.viseme_steps, help="steps of V and of the judge V")
    ap.add_argument("--hidden", type=int, default=ABLATION.gan_hidden or ABLATION.hidden, help="StarGAN hidden width")
    ap.add_argument("--seeds", default="0", help="comma-separated seeds (default 0)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override of the G recipe for every arm alike (repeatable)")
    args = ap.parse_args()
    sizes = replace(ABLATION, minutes=args.minutes, actors=args.actors, stargan_steps=args.steps,
                    viseme_steps=args.viseme_steps, gan_hidden=args.hidden)
    seeds = [int(v) for v in args.seeds.split(",") if v.strip()]
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    t = time.perf_counter()
    docs = [run_ablation((args.out / f"seed{seed}").resolve(), sizes, seed, overrides=tuple(args.set))
            for seed in seeds]
    lines: list[str] = []
    for seed, doc in zip(seeds, docs):
        lines += [f"seed {seed}:", "", *table_lines(doc), ""]
    if len(docs) > 1:
        lines += [f"mean (min..max) over seeds {args.seeds}:", "", *mean_table_lines(docs)]
    first = next(iter(docs[0]["results"].values()))
    title = (f"Ablation: {sizes.minutes:g} min, {sizes.actors} actors x {','.join(sizes.emotions)}; "
             f"{first['takes']} held-out takes, {first['transfers']} transfers per arm; recipes/stargan.toml "
             f"at StarGAN hidden {sizes.gan_hidden or sizes.hidden}, {sizes.stargan_steps} steps, seeds {args.seeds}"
             + (f", overrides {' '.join(args.set)}" if args.set else "") + "; "
             f"{time.perf_counter() - t:.0f} s in all.")
    header = [title, ""]
    with atomic_file(args.out / "ablation.md") as tmp:
        tmp.write_text("\n".join(header + lines) + "\n", encoding="utf-8")
    print("\n" + "\n".join(header + lines))
    print(f"\nwrote {args.out / 'ablation.md'} and {args.out / 'ablation.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
