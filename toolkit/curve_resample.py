"""Resample animation curves to another frame rate by linear interpolation in time.

Frame convention: frame ``i`` of a clip at ``fps`` is the pose at ``t = i / fps`` seconds
and lasts ``1 / fps``, so a clip of ``n`` frames covers ``n / fps`` seconds. The output at
``fps_out`` covers the same duration: ``n * fps_out / fps_in`` frames rounded (halves up, at
least one), output frame ``j`` sampled at ``t = j / fps_out``. Times past the last input frame
(``(n - 1) / fps_in``) hold its value, since there is nothing after it to interpolate to.
Equal rates are an exact copy. The arithmetic is float64; results are float32.

A clip whose file gave each row's real time (Live Link Face timecodes, a CSV time column:
:meth:`Clip.row_times`) and whose rows are not evenly spaced at its rate (dropped frames,
a clock that drifts from the nominal rate) is resampled at those real times instead, so a
dropped frame is a gap that gets interpolated, not a shift of every frame after it; its
output covers the real duration (last row time plus one frame). Lost-frame masks
(:mod:`facts.toolkit.lost`) are carried over: an output frame is lost when it draws on a
lost row.

Offers :func:`resample_curves` (arrays at a rate), :func:`resample_timed` (arrays at given
row times), :func:`sample_at` (an evenly spaced array at given times), :func:`rows_uniform`,
:func:`resample_values` (per-row arrays of a clip) and :func:`resample_clip` (clips). Raises
:class:`~facts.toolkit.errors.FactsError` for a non-positive rate or an empty input.
"""

from __future__ import annotations

import math

import numpy as np

from .clip import Clip
from .errors import FactsError
from .lost import LOST_KEY, POLICY_KEY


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


def _gather(v: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Linear interpolation of rows of ``v`` at fractional row positions ``pos`` (float32 out)."""
    n_in = v.shape[0]
    pos = np.clip(pos, 0.0, n_in - 1)
    i0 = np.floor(pos).astype(np.int64)
    i1 = np.minimum(i0 + 1, n_in - 1)
    w = (pos - i0)[:, None]
    v64 = np.asarray(v, np.float64)
    return (v64[i0] * (1.0 - w) + v64[i1] * w).astype(np.float32)


def resample_timed(values: np.ndarray, times: np.ndarray, fps_out: float, n_out: int) -> np.ndarray:
    """Rows of ``values`` taken at ``times`` (seconds from the first row, non-decreasing)
    sampled at ``j / fps_out`` for ``j < n_out`` (float32; past the last row holds it)."""
    v = np.asarray(values)
    t = np.asarray(times, np.float64)
    if v.ndim != 2 or v.shape[0] == 0 or t.shape != (v.shape[0],):
        raise FactsError(f"curves must be [frames >= 1, controls] with one time per frame, got {v.shape}, {t.shape}")
    pos = np.interp(np.arange(n_out, dtype=np.float64) / float(fps_out), t - t[0], np.arange(len(t), dtype=np.float64))
    return _gather(v, pos)


def sample_at(values: np.ndarray, fps: float, times: np.ndarray) -> np.ndarray:
    """Evenly spaced rows of ``values`` at ``fps`` sampled at ``times`` (seconds; float32)."""
    return _gather(np.asarray(values), np.asarray(times, np.float64) * float(fps))


def rows_uniform(clip: Clip) -> bool:
    """Whether every row's real time is within a quarter frame of ``i / fps``."""
    times = clip.row_times()
    return bool(np.all(np.abs(times - clip.frame_times()) <= 0.25 / clip.fps))


def _timed_frames(clip: Clip, fps: float) -> int:
    """Frames at ``fps`` covering the clip's real duration (last row time plus one frame)."""
    return max(1, math.floor((float(clip.row_times()[-1]) + 1.0 / clip.fps) * fps + 0.5 + 1e-9))


def resample_values(values: np.ndarray, clip: Clip, fps: float, n_out: int | None = None) -> np.ndarray:
    """Per-row ``values`` of ``clip`` (its controls, or e.g. its viseme probabilities) at ``fps``,
    at the rows' real times when they are not evenly spaced (see the module doc)."""
    if rows_uniform(clip):
        return resample_curves(values, clip.fps, fps, n_out)
    return resample_timed(values, clip.row_times(), fps, _timed_frames(clip, fps) if n_out is None else n_out)


def resample_clip(clip: Clip, fps: float) -> Clip:
    """``clip`` at ``fps``: an exact copy when the rate already matches and rows are even.

    The start timecode and the lost-frame mask are kept; other ``extras`` are dropped on a
    rate change because they hold per-row data of the source rate (Live Link Face timecodes,
    Audio2Face joint tracks).
    """
    fps = float(fps)
    uniform = rows_uniform(clip)
    if fps == clip.fps and uniform:
        return clip.replace(values=clip.values.copy())
    values = resample_values(clip.values, clip, fps)
    extras = {}
    lost = clip.extras.get(LOST_KEY)
    if lost is not None and len(lost) == clip.n_frames:
        mask = resample_values(np.asarray(lost, np.float32)[:, None], clip, fps, len(values))[:, 0] > 0
        if mask.any():
            extras = {LOST_KEY: mask, POLICY_KEY: clip.extras.get(POLICY_KEY)}
    return Clip(values, clip.names, fps, clip.start_timecode, clip.source, extras)
