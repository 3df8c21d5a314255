"""The paper's Table 1 ablation on the synthetic paired corpus: none vs cosine vs viseme mouth loss.

Builds a corpus (``facts synth``), aligns it from its TextGrids, builds the dataset, trains the
viseme and style classifiers once, then one StarGAN per mouth loss with identical data, seeds,
sizes and steps, evaluates each final checkpoint with ``facts evaluate`` on the held-out
sentences, and prints the Table 1 analogue with the captured data as the reference row. The
default sizes fit a 2-core CPU in about ten minutes; the figures are from short runs of
small networks (see evaluation/ablation.py for the columns).

    .venv/bin/python bench/ablation.py [-o out/ablation] [--minutes 2] [--steps 600] [--seed 0]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

from facts.commands._ablation import run_ablation, table_lines
from facts.commands._pipeline import ABLATION
from facts.toolkit.atomic import atomic_file


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", type=Path, default=Path("out/ablation"), help="work folder (replaced)")
    ap.add_argument("--minutes", type=float, default=ABLATION.minutes, help="corpus length in minutes")
    ap.add_argument("--steps", type=int, default=ABLATION.stargan_steps, help="StarGAN steps per arm")
    ap.add_argument("--hidden", type=int, default=ABLATION.gan_hidden, help="StarGAN hidden width")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    sizes = replace(ABLATION, minutes=args.minutes, stargan_steps=args.steps, gan_hidden=args.hidden)
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    t = time.perf_counter()
    doc = run_ablation(args.out.resolve(), sizes, args.seed)
    lines = table_lines(doc["results"])
    first = next(iter(doc["results"].values()))
    header = [
        f"Ablation: {first['takes']} held-out takes, {first['transfers']} transfers per arm; "
        f"StarGAN hidden {sizes.gan_hidden}, {sizes.stargan_steps} steps (n_critic {sizes.n_critic}), "
        f"seed {args.seed}; {time.perf_counter() - t:.0f} s in all.",
        "",
    ]
    with atomic_file(args.out / "ablation.md") as tmp:
        tmp.write_text("\n".join(header + lines) + "\n", encoding="utf-8")
    print("\n" + "\n".join(header + lines))
    print(f"\nwrote {args.out / 'ablation.md'} and {args.out / 'ablation.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
