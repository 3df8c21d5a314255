"""What checking a dataset store on open costs (training and evaluation verify every store they open).

Writes a synthetic store (default: one hour of a 52-control rig at 60 fps, 60 one-minute
takes) to a temporary folder and times, best of ``--repeat``:

- ``open_dataset(verify=False)``: the structural checks alone (memory-maps, no data read);
- ``open_dataset()``: the default, which also hashes every file against ``meta.json`` and
  checks every stored value is finite;
- a plain read of the same files (the I/O floor the hash check cannot beat),

and prints seconds, MB/s and the ratio of the verified open to the plain read.

    python bench/bench_dataset_verify.py
    python bench/bench_dataset_verify.py --hours 5 --controls 250
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from facts.datasets.store import open_dataset
from facts.devkit.stores import synthetic_store


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def _read_all(folder: Path) -> None:
    for p in sorted(folder.iterdir()):
        with open(p, "rb") as f:
            while f.read(1 << 20):
                pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, default=1.0, help="hours of animation at 60 fps (default 1)")
    ap.add_argument("--controls", type=int, default=52, help="controls per frame (default 52, ARKit)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure; the best is shown (default 3)")
    args = ap.parse_args()
    takes = max(1, round(args.hours * 60))
    with tempfile.TemporaryDirectory() as tmp:
        ds = synthetic_store(Path(tmp) / "ds", args.controls, takes=takes, frames=3600)
        mb = sum(p.stat().st_size for p in ds.iterdir()) / 1e6
        structural = _best(lambda: open_dataset(ds, verify=False), args.repeat)
        verified = _best(lambda: open_dataset(ds), args.repeat)
        plain = _best(lambda: _read_all(ds), args.repeat)
    print(f"store: {takes * 3600} frames x {args.controls} controls ({args.hours:g} h at 60 fps), {mb:.1f} MB")
    print(f"open, structural checks only : {structural:8.3f} s")
    print(f"open, hashes + finite values  : {verified:8.3f} s  ({mb / verified:7.0f} MB/s)")
    print(f"plain read of the same files  : {plain:8.3f} s  ({mb / plain:7.0f} MB/s)")
    print(f"verified open / plain read    : {verified / plain:8.2f}x")


if __name__ == "__main__":
    main()
