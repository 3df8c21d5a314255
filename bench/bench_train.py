"""Training throughput of the FACTS StarGAN, and what the penalty's GRU kernel costs.

Runs the real :class:`facts.train.train_stargan.StarGANTrainer` step (D step with gradient
penalty every step, G step with the viseme loss every ``n_critic``) on a synthetic dataset
store written to a temporary folder, at the paper's configuration (hidden 256, T 30,
n_critic 5) for several batch sizes, and prints D steps/s and windows/s. Then it times the
critic's penalty pass (forward, input gradient with ``create_graph``, backward) with each GRU
kernel that the device supports: ``native`` (CPU only) and ``unrolled`` everywhere,
``cudnn_off`` on CUDA.

    python bench/bench_train.py                    # CPU, 2 threads, batches 8 32 128
    python bench/bench_train.py --device cuda --batches 32 128 512
    python bench/bench_train.py --set gan.gp_every=4     # an objective-changing option
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import torch

from facts.datasets.store import open_dataset
from facts.devkit.stores import synthetic_store
from facts.train.checkpoint import save_checkpoint
from facts.train.config import load_config
from facts.train.gru import resolve_gp_mode
from facts.train.losses import gradient_penalty
from facts.train.networks import Discriminator, NetSpec, VisemeClassifier
from facts.train.train_stargan import StarGANTrainer
from facts.train.trainer import Env, data_info


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def bench_steps(
    store, viseme_path: Path, run: Path, device: torch.device, batch: int, steps: int, hidden: int,
    overrides: tuple[str, ...] = (),
) -> tuple[float, float]:
    """D steps per wall-clock second of the full training step, and process CPU seconds per step."""
    cfg = load_config(None, [f"batch_size={batch}", f"net.hidden={hidden}", f"viseme_checkpoint={viseme_path}",
                             "precision=fp32" if device.type != "cuda" else "precision=auto", *overrides])
    trainer = StarGANTrainer(cfg, store, run, Env(device=device, amp=device.type == "cuda"))
    for net in trainer.nets.values():
        net.train()
    warm = cfg.gan.n_critic
    for s in range(warm):
        trainer.train_step(s)
    _sync(device)
    t, c = time.perf_counter(), time.process_time()
    for s in range(warm, warm + steps):
        trainer.train_step(s)
    _sync(device)
    return steps / (time.perf_counter() - t), (time.process_time() - c) / steps


def bench_penalty(device: torch.device, n_controls: int, hidden: int, batch: int, mode: str, reps: int) -> float:
    """Seconds per penalty pass (forward, double backward) with GRU kernel ``mode``."""
    d = Discriminator(NetSpec("discriminator", n_controls, (3,), hidden=hidden)).to(device).train()
    real = torch.randn(batch, 30, n_controls, device=device)
    fake = torch.randn(batch, 30, n_controls, device=device)

    def once() -> None:
        d.zero_grad(set_to_none=True)
        gradient_penalty(lambda z: d(z, mode)[0], real, fake).backward()

    once()
    _sync(device)
    t = time.perf_counter()
    for _ in range(reps):
        once()
    _sync(device)
    return (time.perf_counter() - t) / reps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--controls", type=int, default=52, help="controls per frame (ARKit: 52)")
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--batches", type=int, nargs="+", default=[8, 32, 128])
    ap.add_argument("--steps", type=int, default=10, help="timed D steps per batch size")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="training config overrides")
    args = ap.parse_args()
    os.environ.setdefault("FACTS_NO_PROGRESS", "1")
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    load = f", load average {os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else ""
    print(f"device {device}, torch {torch.__version__}, {torch.get_num_threads()} threads{load}, "
          f"{args.controls} controls, hidden {args.hidden}, T 30, {' '.join(args.set) or 'defaults'}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        store = open_dataset(synthetic_store(Path(tmp) / "ds", args.controls))
        spec = NetSpec("viseme", args.controls, (3,), hidden=args.hidden)
        viseme = save_checkpoint(Path(tmp) / "v.safetensors", "viseme", {"viseme": VisemeClassifier(spec)},
                                 data_info(store), {}, 0)
        print("batch  D steps/s  windows/s  CPU s/step")
        for b in args.batches:
            rate, cpu = bench_steps(store, viseme, Path(tmp) / f"run{b}", device, b, args.steps, args.hidden,
                                    tuple(args.set))
            print(f"{b:5d}  {rate:9.2f}  {rate * b:9.1f}  {cpu:10.3f}", flush=True)
    modes = ["native", "unrolled"] if device.type == "cpu" else ["unrolled", "cudnn_off"]
    print(f"penalty pass, batch 32 (default for {device.type}: {resolve_gp_mode('auto', device)})")
    times = {m: bench_penalty(device, args.controls, args.hidden, 32, m, max(3, args.steps // 2)) for m in modes}
    for m, s in times.items():
        print(f"  {m:10s} {s * 1e3:8.1f} ms  ({s / times[modes[0]]:.2f}x {modes[0]})")


if __name__ == "__main__":
    main()
