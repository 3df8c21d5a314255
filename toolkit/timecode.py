"""Timecodes and frame rates: parse and write ``HH:MM:SS:FF.fff`` timecodes, infer rates.

Live Link Face stamps every row with a timecode ``HH:MM:SS:FF.fff``: hours, minutes, seconds,
a frame number ``FF`` counted at the timecode *base* rate (60 in Epic's app, whatever the row
rate) and a sub-frame fraction ``.fff``. A row's position is therefore
``(HH*3600 + MM*60 + SS) * base + FF + 0.fff`` base frames. Timecodes count labels, not
wall-clock time (non-drop-frame), and wrap at 24 hours; both are handled here.

Offers :func:`parse_timecode`, :func:`parse_timecodes` (vectorised), :func:`timecodes_to_frames`,
:func:`infer_base_rate`, :func:`frame_timing` (nominal and measured rate, dropped, repeated and
jumped frames: :class:`FrameTiming`), :func:`format_timecodes`, :func:`snap_rate` and
:data:`STANDARD_RATES`. Parsing problems raise
:class:`ValueError` (:class:`TimecodeError`, carrying the row index, for sequences); callers
turn it into a :class:`~facts.toolkit.errors.FormatError` with the file and line, which only
they know.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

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


def _parse_rows(codes: Sequence[str], rows: np.ndarray, out: np.ndarray) -> None:
    """Parse ``codes[rows]`` one by one into ``out`` (the layouts the vectorised path does not know)."""
    for i in rows.tolist():
        try:
            out[i] = parse_timecode(codes[i])
        except ValueError as e:
            raise TimecodeError(i, str(e)) from None


def parse_timecodes(codes: Sequence[str]) -> np.ndarray:
    """``[n, 4]`` float64 of (hours, minutes, seconds, frames with sub-frame).

    The layout ``HH:MM:SS:FF`` with an optional ``.`` and sub-frame digits of any length
    (Epic writes ``HH:MM:SS:FF.fff``) is parsed vectorised over the byte matrix of all codes;
    only rows in another layout go through :func:`parse_timecode`, which also words the
    errors. Results equal :func:`parse_timecode`'s bit for bit. Raises :class:`TimecodeError`.
    """
    n = len(codes)
    out = np.empty((n, 4), dtype=np.float64)
    try:
        raw = np.array(codes, dtype="S") if n else None
    except (UnicodeEncodeError, ValueError):
        raw = None
    if raw is None or raw.dtype.itemsize < 11:
        _parse_rows(codes, np.arange(n), out)
        return out
    w = raw.dtype.itemsize
    b = raw.view(np.uint8).reshape(n, w)
    head = b[:, :11].astype(np.int64)
    d = head[:, [0, 1, 3, 4, 6, 7, 9, 10]] - 48
    ok = ((d >= 0) & (d <= 9)).all(axis=1)
    ok &= (head[:, 2] == 58) & (head[:, 5] == 58) & ((head[:, 8] == 58) | (head[:, 8] == 59))
    out[:, 0] = d[:, 0] * 10 + d[:, 1]
    out[:, 1] = d[:, 2] * 10 + d[:, 3]
    out[:, 2] = d[:, 4] * 10 + d[:, 5]
    out[:, 3] = d[:, 6] * 10 + d[:, 7]
    ok &= (out[:, 1] <= 59) & (out[:, 2] <= 59)
    if w > 11:
        dot = b[:, 11]
        tail = b[:, 12:]
        digit = (tail >= 48) & (tail <= 57)
        pad = tail == 0
        # Sub-frame digits then padding only; a '.' needs at least one digit (as the regex does).
        ok &= (digit | pad).all(axis=1) & ~(np.maximum.accumulate(pad, axis=1) & digit).any(axis=1)
        ndig = digit.sum(axis=1)
        ok &= ((dot == 46) & (ndig > 0)) | ((dot == 0) & (ndig == 0))
        if tail.shape[1] > 15:  # integers beyond 10**15 would not divide exactly
            ok &= ndig <= 15
            tail, digit = tail[:, :15], digit[:, :15]
        weights = 10 ** np.arange(tail.shape[1] - 1, -1, -1, dtype=np.int64)
        numer = (np.where(digit, tail.astype(np.int64) - 48, 0) * weights).sum(axis=1)
        # numerator / 10**digits in one correctly rounded division: exactly float("0." + digits).
        scale = 10.0 ** (tail.shape[1] - np.where(ndig > 0, ndig, tail.shape[1]))
        frac = np.where(ndig > 0, (numer / scale) / 10.0 ** ndig, 0.0)
        out[:, 3] += frac
    bad = np.flatnonzero(~ok)
    if bad.size:
        _parse_rows(codes, bad, out)
    return out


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


@dataclass(frozen=True)
class FrameTiming:
    """How a take's rows are spaced in time, from their timecodes.

    ``base`` is the timecode base (frames per timecode second) and ``step`` the base frames
    one row normally advances (1 at 60 rows/s on Live Link Face's 60 base, 2 at 30), so the
    ``nominal_rate`` is ``base / step``. ``measured_rate`` is rows over the take's span
    (``None`` for one row). ``dropped`` lists ``(row, frames missing before it)``,
    ``repeated`` the rows whose timecode equals the row before, ``jumps`` ``(row, seconds)``
    for gaps over :data:`JUMP_SECONDS` (rows 0-based).
    """

    base: int
    step: float
    nominal_rate: float
    measured_rate: float | None
    dropped: tuple[tuple[int, int], ...] = ()
    repeated: tuple[int, ...] = ()
    jumps: tuple[tuple[int, float], ...] = ()

    @property
    def regular(self) -> bool:
        """No dropped, repeated or jumped rows."""
        return not (self.dropped or self.repeated or self.jumps)

    def summary(self) -> str:
        """One line: ``nominal 60 fps (base 60, 1 frame a row), measured 59.88 fps``."""
        step = f"{self.step:g} frame{'s' if self.step != 1 else ''} a row"
        measured = "" if self.measured_rate is None else f", measured {self.measured_rate:.2f} fps"
        return f"nominal {self.nominal_rate:g} fps (timecode base {self.base}, {step}){measured}"

    def problems(self, limit: int = 6) -> list[str]:
        """Lines naming dropped and repeated frames and timecode jumps with their frames."""
        out = []
        if self.dropped:
            shown = ", ".join(f"{k} before frame {r}" for r, k in self.dropped[:limit])
            more = f" ... ({len(self.dropped)} gaps in all)" if len(self.dropped) > limit else ""
            out.append(f"dropped frames: {sum(k for _, k in self.dropped)} ({shown}{more})")
        if self.repeated:
            shown = ", ".join(str(r) for r in self.repeated[:limit])
            more = f" ... ({len(self.repeated)} in all)" if len(self.repeated) > limit else ""
            out.append(f"repeated frames (same timecode as the frame before): {len(self.repeated)} (frames {shown}"
                       f"{more})")
        if self.jumps:
            shown = ", ".join(f"{s:.2f} s before frame {r}" for r, s in self.jumps[:limit])
            more = f" ... ({len(self.jumps)} in all)" if len(self.jumps) > limit else ""
            out.append(f"timecode jumps: {len(self.jumps)} ({shown}{more})")
        return out


#: A gap between rows longer than this is a timecode jump rather than dropped frames.
JUMP_SECONDS = 1.0


def frame_timing(frames: np.ndarray, base: int) -> FrameTiming:
    """The :class:`FrameTiming` of rows at ``frames`` (base frames, increasing or equal)."""
    frames = np.asarray(frames, np.float64)
    d = np.diff(frames)
    moving = d[d > 1e-9]
    if not moving.size:
        return FrameTiming(int(base), 1.0, float(base), None)
    median = float(np.median(moving))
    step = float(round(median)) if round(median) >= 1 and abs(median - round(median)) < 0.1 else median
    nominal = snap_rate(base / step)
    span = float(frames[-1] - frames[0])
    measured = base * (len(frames) - 1) / span
    gaps = d / step
    repeated = tuple(int(r) + 1 for r in np.flatnonzero(d <= 1e-9))
    jump = d > JUMP_SECONDS * base
    late = np.flatnonzero((np.rint(gaps) >= 2) & ~jump)
    dropped = tuple((int(r) + 1, int(np.rint(gaps[r])) - 1) for r in late)
    jumps = tuple((int(r) + 1, float(d[r] / base)) for r in np.flatnonzero(jump))
    return FrameTiming(int(base), step, nominal, measured, dropped, repeated, jumps)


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
