"""Timecodes and frame rates: parse and write ``HH:MM:SS:FF.fff`` timecodes, infer rates.

Live Link Face stamps every row with a timecode ``HH:MM:SS:FF.fff``: hours, minutes, seconds,
a frame number ``FF`` counted at the timecode *base* rate (60 in Epic's app, whatever the row
rate) and a sub-frame fraction ``.fff``. A row's position is therefore
``(HH*3600 + MM*60 + SS) * base + FF + 0.fff`` base frames. Timecodes count labels, not
wall-clock time (non-drop-frame), and wrap at 24 hours; both are handled here.

Offers :func:`parse_timecode`, :func:`parse_timecodes`, :func:`timecodes_to_frames`, :func:`infer_base_rate`,
:func:`format_timecodes`, :func:`snap_rate` and :data:`STANDARD_RATES`. Parsing problems raise
:class:`ValueError` (:class:`TimecodeError`, carrying the row index, for sequences); callers
turn it into a :class:`~facts.toolkit.errors.FormatError` with the file and line, which only
they know.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

#: The frame rates snapped to when a measured rate is within tolerance (NTSC rates exact).
STANDARD_RATES: tuple[float, ...] = (
    24000 / 1001, 24.0, 25.0, 30000 / 1001, 30.0, 48000 / 1001, 48.0, 50.0,
    60000 / 1001, 60.0, 90.0, 100.0, 120000 / 1001, 120.0, 240.0,
)

#: Live Link Face's timecode base rate: frame numbers ``FF`` run 0..59.
LLF_BASE_RATE = 60

_BASE_CANDIDATES = (24, 25, 30, 48, 50, 60, 100, 120)
_TC = re.compile(r"^\s*(\d{1,2}):(\d{2}):(\d{2})[:;](\d{1,3})(?:\.(\d+))?\s*$")
_DAY_SECONDS = 24 * 3600


def parse_timecode(text: str) -> tuple[int, int, int, float]:
    """Split ``HH:MM:SS:FF[.fff]`` into hours, minutes, seconds and frames (with sub-frame).

    ``;`` is accepted before the frames (drop-frame notation). Raises :class:`ValueError`
    for anything else, or for minutes/seconds out of range.
    """
    m = _TC.match(text)
    if not m:
        raise ValueError(f"timecode {text!r} is not HH:MM:SS:FF.fff")
    h, mi, s, ff = (int(g) for g in m.groups()[:4])
    sub = m.group(5)
    if mi > 59 or s > 59:
        raise ValueError(f"timecode {text!r} has minutes or seconds over 59")
    return h, mi, s, ff + (float("0." + sub) if sub else 0.0)


class TimecodeError(ValueError):
    """A timecode that does not parse; ``row`` is its index in the sequence given."""

    def __init__(self, row: int, message: str) -> None:
        super().__init__(message)
        self.row = row


def _parse_loop(codes: Sequence[str]) -> np.ndarray:
    out = np.empty((len(codes), 4), dtype=np.float64)
    for i, code in enumerate(codes):
        try:
            out[i] = parse_timecode(code)
        except ValueError as e:
            raise TimecodeError(i, str(e)) from None
    return out


_DIGITS = np.array([0, 1, 3, 4, 6, 7, 9, 10, 12, 13, 14])


def parse_timecodes(codes: Sequence[str]) -> np.ndarray:
    """``[n, 4]`` float64 of (hours, minutes, seconds, frames with sub-frame).

    Epic's fixed layout ``HH:MM:SS:FF.fff`` is parsed vectorised; anything else, and any
    error, goes through :func:`parse_timecode` row by row. Raises :class:`TimecodeError`.
    """
    try:
        raw = np.array(codes, dtype="S") if len(codes) else None
    except (UnicodeEncodeError, ValueError):
        raw = None
    if raw is None or raw.dtype.itemsize != 15:
        return _parse_loop(codes)
    b = raw.view(np.uint8).reshape(len(codes), 15).astype(np.int64)
    d = b[:, _DIGITS] - 48
    ok = ((d >= 0) & (d <= 9)).all(axis=1)
    ok &= (b[:, 2] == 58) & (b[:, 5] == 58) & ((b[:, 8] == 58) | (b[:, 8] == 59)) & (b[:, 11] == 46)
    parts = np.stack([d[:, 0] * 10 + d[:, 1], d[:, 2] * 10 + d[:, 3], d[:, 4] * 10 + d[:, 5],
                      d[:, 6] * 10 + d[:, 7]], axis=1).astype(np.float64)
    parts[:, 3] += (d[:, 8] * 100 + d[:, 9] * 10 + d[:, 10]) / 1000.0
    ok &= (parts[:, 1] <= 59) & (parts[:, 2] <= 59)
    if not ok.all():
        return _parse_loop(codes)
    return parts


def _as_parts(codes: Sequence[str] | np.ndarray) -> np.ndarray:
    if isinstance(codes, np.ndarray) and codes.ndim == 2 and codes.dtype == np.float64:
        return codes
    return parse_timecodes(codes)


def infer_base_rate(codes: Sequence[str] | np.ndarray) -> int:
    """The timecode base rate (frames per timecode second) that best explains ``codes``
    (strings, or what :func:`parse_timecodes` returned for them).

    Bases must exceed the largest frame number seen. Where the seconds field advances, the
    base that makes row spacing most regular wins (ties go to 60, Live Link Face's rate);
    where it never advances, the spacing cannot tell, so 60 is used when it fits.
    """
    parts = _as_parts(codes)
    max_ff = int(parts[:, 3].max()) if len(parts) else 0
    valid = [b for b in _BASE_CANDIDATES if b > max_ff]
    if not valid:
        raise ValueError(f"frame number {max_ff} is too large for any known timecode base")
    secs = parts[:, 0] * 3600 + parts[:, 1] * 60 + parts[:, 2]
    if len(parts) < 3 or not np.any(np.diff(secs) != 0):
        return LLF_BASE_RATE if LLF_BASE_RATE in valid else valid[0]
    best, best_spread = valid[0], np.inf
    for base in valid:
        d = np.diff(secs * base + parts[:, 3])
        spread = float(np.median(np.abs(d - np.median(d)))) + float(np.ptp(d)) * 1e-6
        # Prefer 60 when it is as regular as anything else (within rounding of .fff).
        if spread < best_spread - 1e-9 or (abs(spread - best_spread) <= 1e-9 and base == LLF_BASE_RATE):
            best, best_spread = base, spread
    return best


def timecodes_to_frames(codes: Sequence[str] | np.ndarray, base: int) -> np.ndarray:
    """Absolute position of each timecode in base frames (float64), unwrapping midnight.

    ``codes`` are strings or what :func:`parse_timecodes` returned for them. A timecode
    that goes back by more than 12 hours is taken to have crossed midnight.
    """
    parts = _as_parts(codes)
    frames = (parts[:, 0] * 3600 + parts[:, 1] * 60 + parts[:, 2]) * base + parts[:, 3]
    day = _DAY_SECONDS * base
    back = np.diff(frames) < -day / 2
    if back.any():
        frames[1:] += np.cumsum(back) * day
    return frames


def format_timecodes(n: int, fps: float, start: str | None = None, base: int = LLF_BASE_RATE) -> list[str]:
    """``n`` timecodes ``HH:MM:SS:FF.fff`` for rows at ``fps``, from ``start`` (default 0).

    Row ``i`` sits at ``start + i * base / fps`` base frames, written with a three-digit
    sub-frame; hours wrap at 24. ``start`` is a timecode in the same base.
    """
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"frame rate must be positive, got {fps!r}")
    h, m, s, ff = parse_timecode(start) if start else (0, 0, 0, 0.0)
    first = ((h * 3600 + m * 60 + s) * base + ff) * 1000.0
    # Work in integer thousandths of a base frame so rounding never carries wrongly.
    milli = np.rint(first + np.arange(n, dtype=np.float64) * (1000.0 * base / fps)).astype(np.int64)
    sub = milli % 1000
    frames = milli // 1000
    ff_ = frames % base
    secs = frames // base
    ss = secs % 60
    mm = (secs // 60) % 60
    hh = (secs // 3600) % 24
    return [f"{a:02d}:{b:02d}:{c:02d}:{d:02d}.{e:03d}" for a, b, c, d, e in
            zip(hh.tolist(), mm.tolist(), ss.tolist(), ff_.tolist(), sub.tolist())]


def snap_rate(measured: float, standard_tol: float = 3e-4, decimal_tol: float | None = None) -> float:
    """A measured frame rate tidied: a standard rate within ``standard_tol`` (relative), else
    the shortest decimal within ``decimal_tol`` (default: ``standard_tol``), else as measured.

    The default tolerance separates 29.97 from 30 (they differ by 0.1 %) while absorbing the
    jitter of real captures (Live Link Face rows at 30.005 Hz read as 30); a tight
    ``decimal_tol`` recovers a rate such as 37.3 from precisely written times.
    """
    if not (np.isfinite(measured) and measured > 0):
        raise ValueError(f"frame rate must be positive, got {measured!r}")
    for rate in STANDARD_RATES:
        if abs(measured - rate) <= standard_tol * rate:
            return rate
    tol = standard_tol if decimal_tol is None else decimal_tol
    for digits in range(1, 16):
        candidate = float(f"{measured:.{digits}g}")
        if abs(candidate - measured) <= tol * measured:
            return candidate
    return float(measured)
