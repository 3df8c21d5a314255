"""Generated control signals with a known character, for tests and development scripts.

:func:`ar_noise` is first-order autoregressive noise: each frame keeps a share of the last, so the
share sets how slowly the signal moves (its power spectrum), whatever its level and size.
"""

from __future__ import annotations

import numpy as np


def ar_noise(rng: np.random.Generator, frames: int, width: int, keep: float) -> np.ndarray:
    """``[frames, width]`` noise where each frame keeps ``keep`` of the last (near 1: slow motion),
    scaled to unit spread per column (after a 200-frame start that is dropped)."""
    e = rng.standard_normal((frames + 200, width))
    x = np.zeros_like(e)
    for t in range(1, len(e)):
        x[t] = keep * x[t - 1] + e[t]
    x = x[200:]
    return (x - x.mean(0)) / x.std(0)
