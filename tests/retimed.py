"""Real sample takes with their timecodes rewritten: a phone whose clock drifts, or a gap."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def timecode(milli: int) -> str:
    """``HH:MM:SS:FF.fff`` of a time in thousandths of a 60 fps frame."""
    return (f"{milli // 216_000_000 % 24:02d}:{milli // 3_600_000 % 60:02d}:{milli // 60_000 % 60:02d}:"
            f"{milli // 1000 % 60:02d}.{milli % 1000:03d}")


def retimed_take(src: Path, dst: Path, fps: float, jitter: int = 0, rows: int | None = None,
                 drop: tuple[int, ...] = (), seed: int = 0) -> Path:
    """``src`` (a Live Link Face CSV) with its rows stamped at ``fps`` by Live Link Face's 60 fps
    timecode, ``jitter`` thousandths of a frame of noise on each, the rows in ``drop`` left out
    (a gap), and only the first ``rows`` rows."""
    lines = Path(src).read_text(encoding="utf-8").split("\n")
    body = [line for line in lines[1:] if line.strip()][:rows]
    rng = np.random.default_rng(seed)
    milli = np.rint(12 * 216_000_000 + np.arange(len(body)) * 60_000 / fps + rng.integers(0, jitter + 1, len(body)))
    kept = [f"{timecode(int(m))},{line.split(',', 1)[1]}" for i, (m, line) in enumerate(zip(milli, body))
            if i not in set(drop)]
    dst.write_text("\n".join([lines[0]] + kept) + "\n", encoding="utf-8")
    return dst
