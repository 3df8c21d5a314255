"""How much of the synthetic corpus's style difference the unpaired baselines explain.

Builds a `facts synth` corpus per style set (``classic`` and the default ``expressive``) and
seed, holds out every fourth sentence, estimates the baselines of
:mod:`facts.evaluation.baselines` on the other sentences, and prints, over the held-out
frame-matched pairs that differ on one style axis, each baseline's mean absolute error to the
true take (ARKit-52, whole face and mouth) and the share of the paired difference it explains,
``1 - err(baseline) / err(unchanged input)`` (:func:`facts.evaluation.paired.corpus_shares`).
The aim for the default styles: the mean shift explains at most 0.6 of the face difference.

    python experiments/style_benchmark.py                       # 10 minutes, 3 actors x 3 emotions, seeds 0 1 2
    python experiments/style_benchmark.py --minutes 4 --seeds 0
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("FACTS_NO_PROGRESS", "1")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--actors", type=int, default=3)
    p.add_argument("--emotions", default="neutral,happy,sad")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--styles", default="classic,expressive")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()

    from facts.evaluation.paired import corpus_shares
    from facts.synth.corpus import build_corpus

    seeds = [int(s) for s in args.seeds.split(",")]
    print(f"corpus: {args.minutes:g} min, {args.actors} actors x emotions {args.emotions}; every 4th sentence held out")
    print(f"{'styles':10s} {'seed':>4s} {'pairs':>5s} | face MAE: {'unchanged':>9s} {'mean_sh':>8s} {'moments':>8s}"
          f" | explained: {'mean_sh':>7s} {'moments':>7s} | mouth expl.: {'mean_sh':>7s} {'moments':>7s}"
          f" | {'build':>6s}")
    summary = {}
    for styles in args.styles.split(","):
        rows = []
        for seed in seeds:
            with tempfile.TemporaryDirectory() as d:
                t = time.perf_counter()
                manifest = build_corpus(Path(d) / "corpus", actors=args.actors, emotions=args.emotions.split(","),
                                        minutes=args.minutes, seed=seed, workers=args.workers, styles=styles)
                built = time.perf_counter() - t
                r = corpus_shares(manifest)
            shares = [r.explained(b, part) for part in ("face", "mouth") for b in ("mean_shift", "moment_matching")]
            rows.append(shares)
            print(f"{styles:10s} {seed:4d} {r.pairs:5d} | face MAE: {r.face['unchanged']:9.4f}"
                  f" {r.face['mean_shift']:8.4f}"
                  f" {r.face['moment_matching']:8.4f} | explained: {shares[0]:7.3f} {shares[1]:7.3f}"
                  f" | mouth expl.: {shares[2]:7.3f} {shares[3]:7.3f} | {built:5.1f}s")
        summary[styles] = np.array(rows)
    print("mean (spread = max - min) over seeds of the share explained:")
    for styles, a in summary.items():
        cells = [f"{a[:, k].mean():.3f} ({np.ptp(a[:, k]):.3f})" for k in range(4)]
        print(f"  {styles:10s} face: mean shift {cells[0]}, moments {cells[1]};"
              f" mouth: mean shift {cells[2]}, moments {cells[3]}")
    if "expressive" in summary:
        share = summary["expressive"][:, 0].mean()
        print(f"expressive, mean shift, face: {share:.3f} explained;"
              f" ratio to the aim 0.60: {share / 0.6:.2f} (<= 1 meets it)")
    if "classic" in summary and "expressive" in summary:
        print(f"ratio expressive / classic (mean shift, face): {share / summary['classic'][:, 0].mean():.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
