"""Resample animation curves to another frame rate by linear interpolation in time.

Frame convention: frame ``i`` of a clip at ``fps`` is the pose at ``t = i / fps`` seconds
and lasts ``1 / fps``, so a clip of ``n`` frames covers ``n / fps`` seconds. The output at
``fps_out`` covers the same duration: ``n * fps_out / fps_in`` frames rounded (halves up, at
least one), output frame ``j`` sampled at ``t = j / fps_out``. Times past the last input frame
(``(n - 1) / fps_in``) hold its value, since there is nothing after it to interpolate to.
Equal rates are an exact copy. The arithmetic is float64; results are float32.

Offers :func:`resample_curves` (arrays) and :func:`resample_clip` (clips). Raises
:class:`~facts.toolkit.errors.FactsError` for a non-positive rate or an empty input.
"""

from __future__ import annotations

import math

import numpy as np

from .clip import Clip
from .errors import FactsError


def output_frames(n_in: int, fps_in: float, fps_out: float) -> int:
    """Frames at ``fps_out`` covering ``n_in`` frames at ``fps_in``: ``n*out/in`` rounded
    half up (a hair of tolerance absorbs float error), at least 1."""
    return max(1, math.floor(n_in * fps_out / fps_in + 0.5 + 1e-9))


def resample_curves(values: np.ndarray, fps_in: float, fps_out: float, n_out: int | None = None) -> np.ndarray:
    """``values[frames, controls]`` at ``fps_in`` resampled to ``fps_out`` (float32).

    ``n_out`` fixes the number of output frames (default :func:`output_frames`).
    """
    for what, rate in (("input", fps_in), ("output", fps_out)):
        if not (math.isfinite(rate) and rate > 0):
            raise FactsError(f"{what} frame rate must be a positive number, got {rate!r}")
    v = np.asarray(values)
    if v.ndim != 2 or v.shape[0] == 0:
        raise FactsError(f"curves must be [frames >= 1, controls], got shape {v.shape}")
    n_in = v.shape[0]
    if n_out is None:
        n_out = output_frames(n_in, fps_in, fps_out)
    if n_out < 1:
        raise FactsError(f"n_out must be at least 1, got {n_out}")
    if fps_in == fps_out and n_out == n_in:
        return np.array(v, dtype=np.float32, copy=True)
    # Position in input frames, computed as (j * fps_in) / fps_out: one rounding, so rate
    # ratios such as 60 -> 30 land exactly on input frames.
    pos = np.arange(n_out, dtype=np.float64) * float(fps_in) / float(fps_out)
    near = np.rint(pos)
    pos = np.where(np.abs(pos - near) <= 1e-9 * np.maximum(1.0, pos), near, pos)
    pos = np.clip(pos, 0.0, n_in - 1)
    i0 = np.floor(pos).astype(np.int64)
    i1 = np.minimum(i0 + 1, n_in - 1)
    w = (pos - i0)[:, None]
    v64 = v.astype(np.float64)
    out = v64[i0] * (1.0 - w) + v64[i1] * w
    return out.astype(np.float32)


def resample_clip(clip: Clip, fps: float) -> Clip:
    """``clip`` at ``fps``: an exact copy when the rate already matches.

    The start timecode is kept; ``extras`` are dropped on a rate change because they hold
    per-row data of the source rate (Live Link Face timecodes, Audio2Face joint tracks).
    """
    fps = float(fps)
    if fps == clip.fps:
        return clip.replace(values=clip.values.copy())
    return Clip(resample_curves(clip.values, clip.fps, fps), clip.names, fps, clip.start_timecode, clip.source, {})
