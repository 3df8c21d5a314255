"""Bounds on what a file or an option may make facts allocate.

A 3 MB ``.npz`` can declare gigabytes of arrays, and ``--fps 1e7`` asks a resampler for
millions of frames per second of animation; both are refused with one line before any memory
is taken. :data:`MAX_NPZ_BYTES` bounds the arrays one ``.npz`` may hold once loaded (an hour
of a 400-control rig at 60 fps is 350 MB), :data:`MAX_FPS` the frame rates facts produces.
:func:`check_fps` raises :class:`~facts.toolkit.errors.FactsError`.
"""

from __future__ import annotations

import math

from .errors import FactsError

MAX_NPZ_BYTES = 1 << 30
MAX_FPS = 1000.0


def check_fps(value: float | None, option: str) -> None:
    """Refuse a frame rate that is not finite, not positive or above :data:`MAX_FPS`."""
    if value is None:
        return
    if not (math.isfinite(value) and 0 < value <= MAX_FPS):
        raise FactsError(f"{option} must be a frame rate above 0 and at most {MAX_FPS:g} fps, got {value:g}")
