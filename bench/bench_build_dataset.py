"""Benchmark ``facts build-dataset``: throughput and peak memory for two corpus sizes.

For each size (minutes of 60 fps animation) it writes a synthetic corpus, then builds the
dataset in a fresh subprocess that reports its wall time and peak resident memory
(``ru_maxrss``). A baseline subprocess that only imports the build module gives the memory
floor. Printed per size: frames, build seconds, frames per second, peak RSS, RSS above the
baseline, the CPU seconds it used (with its workers; a fair figure on a busy machine), and
the size of the output arrays (``frames.npy`` + ``visemes.npy``): memory above
the baseline stays flat while the output grows, because takes are streamed to disk. Last, the
rate at which :class:`~facts.datasets.loader.DeviceWindowSampler` serves batches on the CPU.

With ``--synth`` the corpus comes from :func:`facts.synth.corpus.build_corpus` (about 2
minutes per 30 minutes of speech; its aligned files are then made from its TextGrids with
``facts align --manifest --source textgrid``); otherwise clips are
synthesised directly: Live Link Face CSVs (10 s takes, 3 emotions x 2 actors) with aligned
files, so reading and parsing real-format text dominates as it would in practice.

usage: python bench/bench_build_dataset.py [--minutes 7.5 30] [--jobs 1 2] [--format livelinkface|npz] [--workdir DIR]

Peak RSS of a ``--jobs N`` run is the parent's alone (the workers each hold at most two takes).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CHILD = r"""
import json, resource, sys, time
from facts.datasets.build import BuildOptions, build_dataset
if sys.argv[1] == "baseline":
    print(json.dumps({"maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
    raise SystemExit
t0 = time.perf_counter()
report = build_dataset(sys.argv[1], sys.argv[2], BuildOptions(rig="auto"), force=True, jobs=int(sys.argv[3]))
seconds = time.perf_counter() - t0
usage = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
cpu = sum(u.ru_utime + u.ru_stime for u in usage)
print(json.dumps({"seconds": seconds, "cpu": cpu, "frames": report.meta["frames"],
                  "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def synthesise(folder: Path, minutes: float, fmt: str, seed: int = 0) -> Path:
    """Write ``minutes`` of 60 fps takes (10 s each) with aligned files; return the manifest."""
    from facts.phonemes.aligned import AlignedTake, write_aligned
    from facts.phonemes.visemes import N_VISEMES
    from facts.toolkit.arkit import ARKIT_52
    from facts.toolkit.clip import Clip
    from facts.toolkit.formats import write_clip
    from facts.toolkit.manifest import write_manifest

    rng = np.random.default_rng(seed)
    fps, take_s = 60.0, 10.0
    n_takes = max(1, round(minutes * 60 / take_s))
    frames = int(take_s * fps)
    t = np.arange(frames)[:, None] / fps
    ext = ".npz" if fmt == "npz" else ".csv"
    rows = []
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(n_takes):
        emotion = ("happy", "neutral", "sad")[k % 3]
        actor = ("a1", "a2")[(k // 3) % 2]
        values = 0.5 + 0.4 * np.sin(t * rng.uniform(0.5, 4, 52) + rng.uniform(0, 6.3, 52))
        clip = Clip(values.clip(0, 1).astype(np.float32), ARKIT_52, fps)
        name = f"take{k:04d}"
        write_clip(clip, folder / f"{name}{ext}", format=fmt)
        logits = rng.standard_normal((frames, N_VISEMES))
        probs = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
        write_aligned(
            folder / f"{name}.aligned.npz",
            AlignedTake(
                np.log(np.full((frames, 2), 0.5)), probs, np.arange(frames) / fps, fps, ("<pad>", "a"), "bench"
            ),
        )
        rows.append(
            {
                "take": name,
                "animation": f"{name}{ext}",
                "aligned": f"{name}.aligned.npz",
                "sentence": f"s{k % 7}",
                "emotion": emotion,
                "actor": actor,
            }
        )
    return write_manifest(folder / "manifest.csv", rows)


def corpus(folder: Path, minutes: float, fmt: str, use_synth: bool) -> Path:
    """The manifest of a corpus of about ``minutes`` of animation."""
    if use_synth:
        try:
            from facts.synth.corpus import build_corpus
        except ImportError:
            print("facts.synth.corpus is not available; synthesising clips directly", file=sys.stderr)
        else:
            from facts.cli import main as cli

            manifest = Path(build_corpus(folder, actors=2, minutes=minutes, seed=0, overwrite=True))
            # The corpus's `aligned` column names files `facts align` writes, from its TextGrids.
            if cli(["align", "--manifest", str(manifest), "--source", "textgrid"]):
                raise SystemExit("facts align failed on the synthetic corpus")
            return manifest
    return synthesise(folder, minutes, fmt)


def child(*args: str) -> dict:
    env = dict(os.environ, FACTS_NO_PROGRESS="1")
    out = subprocess.run([sys.executable, "-c", CHILD, *args], capture_output=True, text=True, env=env)
    if out.returncode:
        raise SystemExit(out.stderr)
    return json.loads(out.stdout.strip().splitlines()[-1])


def sampler_rate(dataset: Path, batch: int = 32, steps: int = 200) -> str:
    """Batches per second of DeviceWindowSampler on the CPU (what a training step waits for)."""
    import torch

    from facts.datasets.loader import DeviceWindowSampler
    from facts.datasets.store import open_dataset

    # One thread: on a shared machine torch's thread pool waits on busy cores for tiny gathers.
    torch.set_num_threads(1)
    sampler = DeviceWindowSampler(open_dataset(dataset), "train", batch, "cpu", seed=0)
    sampler.sample()
    t0 = time.perf_counter()
    for _ in range(steps):
        sampler.sample()
    rate = steps / (time.perf_counter() - t0)
    return f"DeviceWindowSampler on cpu (1 thread): {rate:.0f} batches/s of {batch} x {sampler.window} frames"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, nargs="+", default=[7.5, 30.0])
    p.add_argument("--format", choices=("livelinkface", "npz"), default="livelinkface")
    p.add_argument("--synth", action="store_true", help="use facts.synth.corpus.build_corpus")
    p.add_argument(
        "--jobs", type=int, nargs="+", default=[1, 2], help="worker processes to time (each size, each count)"
    )
    p.add_argument("--workdir", type=Path, default=None)
    args = p.parse_args()
    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench-build-dataset-"))
    base = child("baseline")["maxrss_kb"] / 1024
    print(f"baseline (imports only): {base:.0f} MiB peak RSS")
    print(
        f"{'minutes':>8} {'jobs':>5} {'frames':>9} {'build s':>8} {'frames/s':>10} {'cpu s':>7} "
        f"{'frames/cpu-s':>13} {'peak MiB':>9} {'above base':>11} {'output MiB':>11}"
    )
    for minutes in args.minutes:
        folder = work / f"corpus-{minutes:g}min"
        t0 = time.perf_counter()
        manifest = corpus(folder, minutes, args.format, args.synth)
        gen = time.perf_counter() - t0
        print(f"corpus of {minutes:g} min written in {gen:.0f} s: {manifest}")
        for jobs in args.jobs:
            out = work / f"ds-{minutes:g}min"
            r = child(str(manifest), str(out), str(jobs))
            peak = r["maxrss_kb"] / 1024
            output = sum((out / n).stat().st_size for n in ("frames.npy", "visemes.npy")) / 2**20
            print(
                f"{minutes:8g} {jobs:5d} {r['frames']:9d} {r['seconds']:8.2f} {r['frames'] / r['seconds']:10.0f} "
                f"{r['cpu']:7.2f} {r['frames'] / r['cpu']:13.0f} {peak:9.0f} {peak - base:11.0f} {output:11.1f}"
            )
    print(sampler_rate(out))
    print(f"work folder: {work}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
