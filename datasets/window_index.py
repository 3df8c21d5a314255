"""Window indices: the start frame of every ``T``-frame window, never crossing a take.

Takes are stored back to back in one ``[F, N]`` array; take ``k`` occupies frames
``offsets[k] : offsets[k] + lengths[k]``. A window is just its global start frame (windows
are never copied): take ``k`` gives starts ``offsets[k] + 0, stride, 2*stride, ...`` up to
``lengths[k] - T``. Takes shorter than ``T`` give none. Everything is vectorised (no Python
loop per window), so indexing a corpus of any size is instant.
"""

from __future__ import annotations

import numpy as np

from facts.toolkit.errors import FactsError


def windows_per_take(lengths: np.ndarray, window: int, stride: int) -> np.ndarray:
    """int64 ``[K]``: how many windows each take gives."""
    _check(window, stride)
    lengths = np.asarray(lengths, np.int64)
    return np.where(lengths >= window, (lengths - window) // stride + 1, 0).astype(np.int64)


def window_starts(offsets: np.ndarray, lengths: np.ndarray, window: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """``(starts, take_of_window)``: int64 ``[W]`` global start frames and their take indices.

    Windows are ordered by take (in the given order), then by start.
    """
    offsets = np.asarray(offsets, np.int64)
    counts = windows_per_take(lengths, window, stride)
    takes = np.repeat(np.arange(len(counts), dtype=np.int64), counts)
    # Position of each window within its take: a global arange minus each take's first index.
    first = np.cumsum(counts) - counts
    within = np.arange(int(counts.sum()), dtype=np.int64) - np.repeat(first, counts)
    return offsets[takes] + within * stride, takes


def _check(window: int, stride: int) -> None:
    if int(window) < 1:
        raise FactsError(f"the window must be at least 1 frame, got {window}")
    if int(stride) < 1:
        raise FactsError(f"the stride must be at least 1 frame, got {stride}")
