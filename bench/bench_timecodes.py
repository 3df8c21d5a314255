"""Benchmark Live Link Face timecode parsing: vectorised against the row-by-row reference.

Builds the timecode column of a corpus (default 30 minutes of 60 fps rows, 108,000 rows of
``HH:MM:SS:FF.fff`` with the millisecond jitter of real captures, also in ``HH:MM:SS:FF`` and
with a longer sub-frame, which used to fall back to the loop) and times, in CPU seconds:

- reference: the row-by-row parser ``facts build-dataset`` used (kept here only, as the
  reference): a regular expression per row, then the base-frame position;
- facts: :func:`facts.toolkit.timecode.parse_timecodes` (vectorised over the byte matrix)
  and :func:`~facts.toolkit.timecode.timecodes_to_frames`.

Both must give identical float64 positions (checked). Printed per layout: rows, frames per
CPU-second for each and the ratio; then the whole Live Link Face read (text to clip) of the
same corpus written as 10 s takes, in frames per CPU-second.

usage: python bench/bench_timecodes.py [--minutes 30] [--repeats 3]
"""

from __future__ import annotations

import argparse
import re
import tempfile
import time
from pathlib import Path

import numpy as np

_TC = re.compile(r"^\s*(\d{1,2}):(\d{2}):(\d{2})[:;](\d{1,3})(?:\.(\d+))?\s*$")


def reference_frames(codes: list[str], base: int) -> np.ndarray:
    """The row-by-row parse: one regular expression match and float() per row."""
    out = np.empty(len(codes), dtype=np.float64)
    for i, code in enumerate(codes):
        m = _TC.match(code)
        if not m:
            raise ValueError(f"timecode {code!r} is not HH:MM:SS:FF.fff")
        h, mi, s, ff = (int(g) for g in m.groups()[:4])
        sub = m.group(5)
        if mi > 59 or s > 59:
            raise ValueError(f"timecode {code!r} has minutes or seconds over 59")
        out[i] = (h * 3600.0 + mi * 60.0 + s) * base + (ff + (float("0." + sub) if sub else 0.0))
    return out


def vectorised_frames(codes: list[str], base: int) -> np.ndarray:
    from facts.toolkit.timecode import parse_timecodes, timecodes_to_frames

    return timecodes_to_frames(parse_timecodes(codes), base)


def corpus_codes(rows: int, layout: str, seed: int = 0) -> list[str]:
    """Timecodes of ``rows`` rows about 1.002 base frames apart, with a millisecond of jitter."""
    rng = np.random.default_rng(seed)
    milli = (np.arange(rows) * 1002 + rng.integers(0, 3, rows) + (19 * 3600 + 55 * 60 + 16) * 60_000 + 26_689)
    h, rest = np.divmod(milli, 3600 * 60_000)
    m, rest = np.divmod(rest, 60 * 60_000)
    s, rest = np.divmod(rest, 60_000)
    ff, sub = np.divmod(rest, 1000)
    parts = zip((h % 24).tolist(), m.tolist(), s.tolist(), ff.tolist(), sub.tolist())
    if layout == "HH:MM:SS:FF":
        return [f"{a:02d}:{b:02d}:{c:02d}:{d:02d}" for a, b, c, d, _ in parts]
    if layout == "HH:MM:SS:FF.ffffff":
        return [f"{a:02d}:{b:02d}:{c:02d}:{d:02d}.{e:03d}417" for a, b, c, d, e in parts]
    return [f"{a:02d}:{b:02d}:{c:02d}:{d:02d}.{e:03d}" for a, b, c, d, e in parts]


def cpu_rate(fn, codes: list[str], repeats: int) -> tuple[float, np.ndarray]:
    """Best frames per CPU-second over ``repeats`` runs, and the result."""
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.process_time()
        out = fn(codes, 60)
        best = min(best, time.process_time() - t0)
    return len(codes) / best, out


def read_rate(minutes: float, repeats: int) -> str:
    """Frames per CPU-second of reading the corpus as Live Link Face takes (10 s each)."""
    from facts.toolkit.arkit import ARKIT_52
    from facts.toolkit.clip import Clip
    from facts.toolkit.formats import read_clip, write_clip

    rng = np.random.default_rng(0)
    takes = max(1, round(minutes * 6))
    with tempfile.TemporaryDirectory(prefix="bench-timecodes-") as d:
        paths = []
        for k in range(takes):
            clip = Clip(rng.random((600, 52), dtype=np.float32), ARKIT_52, 60.0, "19:55:16:26.689")
            paths.append(write_clip(clip, Path(d) / f"t{k}.csv", format="livelinkface"))
        best = float("inf")
        for _ in range(repeats):
            t0 = time.process_time()
            for p in paths:
                read_clip(p)
            best = min(best, time.process_time() - t0)
    return f"Live Link Face read (text to clip), {takes} takes of 600 rows: {takes * 600 / best:,.0f} frames/CPU-s"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    rows = int(args.minutes * 60 * 60)
    print(f"{'layout':<20} {'rows':>8} {'reference frames/CPU-s':>23} {'facts frames/CPU-s':>19} {'ratio':>7}")
    for layout in ("HH:MM:SS:FF.fff", "HH:MM:SS:FF", "HH:MM:SS:FF.ffffff"):
        codes = corpus_codes(rows, layout)
        ref, a = cpu_rate(reference_frames, codes, args.repeats)
        new, b = cpu_rate(vectorised_frames, codes, args.repeats)
        if not np.array_equal(a, b):
            raise SystemExit(f"{layout}: the vectorised parse differs from the reference")
        print(f"{layout:<20} {rows:8d} {ref:23,.0f} {new:19,.0f} {new / ref:6.1f}x")
    print("identical positions (bit for bit) in every layout")
    print(read_rate(args.minutes, args.repeats))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
