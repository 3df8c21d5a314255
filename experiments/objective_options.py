"""What the objective-changing speed options do to a short run: time and validation metrics.

Builds the ablation's synthetic corpus and dataset (``facts synth``, ``align``,
``build-dataset``), trains the viseme and style classifiers once, then one StarGAN per arm and
seed with the same data, sizes and number of G steps (``--g-steps``; D steps = G steps x
n_critic): the paper's schedule (``gan.n_critic=5``, penalty every step) against lazy
regularisation (``gan.gp_every=4``), fewer critic steps (``gan.n_critic=2``) and bf16
autocast on the CPU (``precision=bf16``, not an objective change but a precision one; with
``gan.gp_precision=amp`` the penalty's passes too). Prints, per
arm, the median wall time of the StarGAN run and the final validation metrics (mean and min..max over
seeds): ``style_acc`` (E's accuracy on the target style), ``viseme_agreement``, ``score``,
``cycle``, ``jitter_ratio``; and the unchanged input as the baseline row (its style accuracy
is E's rate of calling the source the target, its viseme agreement 1 by definition).

    .venv/bin/python experiments/objective_options.py [-o out/options] [--g-steps 120] [--seeds 0 1] [--arms 0 3]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

from facts.commands._pipeline import (
    ABLATION,
    _net,
    _schedule,
    cli,
    make_dataset,
    train_classifiers,
)

ARMS: dict[str, list[str]] = {
    "paper (n_critic 5, penalty every step)": ["gan.n_critic=5", "gan.gp_every=1"],
    "gan.gp_every=4": ["gan.n_critic=5", "gan.gp_every=4"],
    "gan.n_critic=2": ["gan.n_critic=2", "gan.gp_every=1"],
    "precision=bf16 (CPU autocast, penalty fp32)": ["gan.n_critic=5", "gan.gp_every=1", "precision=bf16"],
    "precision=bf16 gan.gp_precision=amp (penalty bf16 too)": ["gan.n_critic=5", "gan.gp_every=1", "precision=bf16",
                                                              "gan.gp_precision=amp"],
}
COLUMNS = ("style_acc", "viseme_agreement", "score", "cycle", "jitter_ratio")


def last_val(run: Path) -> dict[str, float]:
    """The final validation row of a run's ``metrics.jsonl``."""
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text(encoding="utf-8").splitlines() if line]
    return [r for r in rows if r["phase"] == "val"][-1]


def identity_row(data: Path, style: Path, viseme: Path, seed: int) -> dict[str, float]:
    """Validation metrics of G = identity (the unchanged input), same targets as training's validation."""
    import torch

    from facts.datasets.store import open_dataset
    from facts.train.config import load_config
    from facts.train.train_stargan import StarGANTrainer
    from facts.train.trainer import Env

    net = _net(ABLATION, seed, "stargan.toml", ABLATION.gan_hidden)  # ["--config", recipe, key=value...]
    cfg = load_config(net[1], [*net[2:], f"viseme_checkpoint={viseme}", f"style_checkpoint={style}",
                               "precision=fp32"])
    trainer = StarGANTrainer(cfg, open_dataset(data), data.parent / "identity-run", Env(device=torch.device("cpu")))

    class Identity(torch.nn.Module):
        def forward(self, x: torch.Tensor, style: torch.Tensor, h0: object = None) -> tuple[torch.Tensor, None]:
            return x, None

    trainer.deployed_generator = lambda: Identity()
    with torch.no_grad():
        return trainer.validate()


def _spread(values: list[float]) -> str:
    """``mean (min..max)`` of ``values`` (just the value for one)."""
    if len(values) == 1:
        return f"{values[0]:.3f}"
    return f"{statistics.mean(values):.3f} ({min(values):.3f}..{max(values):.3f})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", type=Path, default=Path("out/options"), help="work folder (replaced)")
    ap.add_argument("--g-steps", type=int, default=120, help="G steps per run (D steps = G steps x n_critic)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--arms", type=int, nargs="+", default=list(range(len(ARMS))),
                    help="which arms to run, by position (0: the paper's)")
    ap.add_argument("--report", action="store_true",
                    help="print the table from the runs already under --out (no training; wall times unknown)")
    args = ap.parse_args()
    root = args.out.resolve()
    sizes = replace(ABLATION)
    if args.report:
        data, runs = root / "dataset", root / "runs"
        viseme, style = runs / "viseme" / "best.safetensors", runs / "style" / "best.safetensors"
    else:
        if args.out.exists():
            shutil.rmtree(args.out)
        root.mkdir(parents=True)
        _, data = make_dataset(root, sizes, 0)
        viseme, style = train_classifiers(root, data, sizes, 0)
    results: dict[str, list[tuple[float, dict[str, float]]]] = {}
    for arm, (name, keys) in enumerate(ARMS.items()):
        if arm not in args.arms:
            continue
        n_critic = int(keys[0].split("=")[1])
        steps = args.g_steps * n_critic
        for seed in args.seeds:
            run = root / "runs" / f"stargan-{arm}-{seed}"
            if args.report:
                results.setdefault(name, []).append((float("nan"), last_val(run)))
                continue
            t = time.perf_counter()
            cli(["train", "stargan", "--data", str(data), "--run", str(run),
                 *_net(sizes, seed, "stargan.toml", sizes.gan_hidden), *_schedule(steps), *keys,
                 "loss.mouth=viseme", f"viseme_checkpoint={viseme.resolve()}", f"style_checkpoint={style.resolve()}",
                 "threads=1"])
            results.setdefault(name, []).append((time.perf_counter() - t, last_val(run)))
    base = identity_row(data, style.resolve(), viseme.resolve(), args.seeds[0])
    title = (f"StarGAN (recipes/stargan.toml) hidden {sizes.gan_hidden or sizes.hidden}, batch {sizes.batch}, "
             f"{args.g_steps} G steps per run, "
             f"seeds {' '.join(map(str, args.seeds))}, 1 thread; metrics: final validation, mean (min..max) over seeds")
    lines = [title, "",
             "| arm | D steps | wall s (median) | " + " | ".join(COLUMNS) + " |",
             "| --- | ---: | ---: | " + " | ".join("---:" for _ in COLUMNS) + " |"]
    lines.append("| unchanged input | | | " + " | ".join(f"{base.get(c, float('nan')):.3f}" for c in COLUMNS) + " |")
    for name, runs in results.items():
        n_critic = int(ARMS[name][0].split("=")[1])
        cells = [_spread([v[c] for _, v in runs]) for c in COLUMNS]
        lines.append(f"| {name} | {args.g_steps * n_critic} | {statistics.median(w for w, _ in runs):.0f} | "
                     + " | ".join(cells) + " |")
    print("\n" + "\n".join(lines))
    (root / "options.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
