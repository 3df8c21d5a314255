"""A dependency-free progress bar for long work, with rate and ETA, on standard error.

On a terminal it redraws one line; elsewhere (CI logs, pipes) it prints a line at most every
few seconds, so logs stay readable. ``FACTS_NO_PROGRESS=1`` silences it.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable, Iterator
from typing import TextIO, TypeVar

T = TypeVar("T")


def _fmt_seconds(s: float) -> str:
    s = int(max(s, 0))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m:02d}:{sec:02d}"


class Progress:
    """Progress over ``total`` units (``None`` when unknown); use as a context manager."""

    def __init__(self, total: int | None, desc: str = "", unit: str = "it", stream: TextIO | None = None) -> None:
        self.total = total
        self.desc = desc
        self.unit = unit
        self.stream = stream or sys.stderr
        self.n = 0
        self.postfix = ""
        self._start = time.monotonic()
        self._last = 0.0
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._enabled = os.environ.get("FACTS_NO_PROGRESS", "") in ("", "0")
        self._interval = 0.1 if self._tty else 5.0

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def update(self, n: int = 1, postfix: str | None = None) -> None:
        """Advance by ``n`` units; redraw when enough time has passed."""
        self.n += n
        if postfix is not None:
            self.postfix = postfix
        now = time.monotonic()
        if now - self._last >= self._interval:
            self._last = now
            self._draw(final=False)

    def line(self) -> str:
        """The current status line (also what is drawn)."""
        elapsed = time.monotonic() - self._start
        rate = self.n / elapsed if elapsed > 0 else 0.0
        if self.total:
            frac = min(self.n / self.total, 1.0)
            width = 24
            bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
            eta = (self.total - self.n) / rate if rate > 0 else 0.0
            body = f"[{bar}] {self.n}/{self.total} {rate:.1f} {self.unit}/s ETA {_fmt_seconds(eta)}"
        else:
            body = f"{self.n} {self.unit} {rate:.1f} {self.unit}/s {_fmt_seconds(elapsed)}"
        text = f"{self.desc}: {body}" if self.desc else body
        return f"{text} {self.postfix}".rstrip()

    def _draw(self, final: bool) -> None:
        if not self._enabled:
            return
        if self._tty:
            self.stream.write("\r\x1b[K" + self.line() + ("\n" if final else ""))
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def close(self) -> None:
        """Draw the final state once."""
        self._draw(final=True)


def progress(items: Iterable[T], total: int | None = None, desc: str = "", unit: str = "it") -> Iterator[T]:
    """Iterate ``items`` with a progress bar."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)
    with Progress(total, desc, unit) as bar:
        for item in items:
            yield item
            bar.update()
