"""The time model ``facts transfer`` and ``facts live`` share: where each row lands on the model's frames.

A generator steps once per frame of its own rate (its card's fps). A take's rows and a
stream's packets carry times (Live Link Face timecodes, packet frame numbers, a CSV time
column, or ``i / fps``), and phones do not keep the nominal rate: one runs at 59.90 fps by its
timecodes, another drops a frame, a 30 Hz take is numbered in steps of two on a 60 fps base.
The rule, the same offline and live, so a relayed stream and ``facts transfer`` of its
recording give the same values:

- times count in ticks of 1/60000 s (:data:`TICKS_PER_SECOND`: a thousandth of a frame of
  Live Link Face's 60 fps timecode, the precision of its CSV stamps), so a time written to a
  take and read back is the time the relay saw;
- a row sits on the model frame nearest its time counted from the first row of its segment
  (halves go up), and at least one frame after the row before: rows are never merged. A clock
  that runs slow (59.90 fps against 60) lands a row two frames after the one before about once
  every 600 rows; a clock that runs fast goes one frame per row;
- the frames between two rows (dropped frames, a 30 Hz take into a 60 Hz model, whatever its
  frame numbers) are linear between the two rows; a row's output is the network's output on
  the row's own frame, so nothing is resampled on the way out;
- a row whose time is not after the row before (a repeated timecode, a duplicate or late
  packet) is stale: it is not fed to the network; offline it keeps the output of the row
  before, live it is dropped;
- a gap of more than ``reset_after`` seconds, either way, starts a new segment from a fresh
  network state (the relay's default and ``facts transfer``'s are both
  :data:`DEFAULT_RESET_AFTER`).

A take more than :data:`DRIFT_TOLERANCE` faster than the model cannot go one row per frame
without being slowed down: :func:`needs_resampling` says so, ``facts transfer`` resamples it
at its rows' real times instead and ``facts live`` relays it one frame per packet, with a
warning.

Offers :class:`FrameClock` (one stream, row by row), :func:`between` (the frames one row
feeds), :func:`to_ticks`, :func:`clip_ticks`, :func:`plan_rows` (:class:`RowPlan`),
:func:`run_on_grid` (a whole take), :func:`grid_effect` (what the rule does to a take, for
``facts info``) and :func:`check_reset_after`. Raises
:class:`~facts.toolkit.errors.FactsError` for a ``reset_after`` outside its range.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .clip import Clip
from .errors import FactsError

TICKS_PER_SECOND = 60000
#: A take or stream up to this much faster than the model still goes one row per frame.
DRIFT_TOLERANCE = 0.01
DEFAULT_RESET_AFTER = 0.5
#: The longest gap bridged with in-between frames (it bounds the frames one packet feeds).
MAX_RESET_AFTER = 10.0
STALE, START, STEP = "stale", "start", "step"


def check_reset_after(seconds: float, option: str = "--reset-after") -> float:
    """``seconds`` when it is finite and in (0, :data:`MAX_RESET_AFTER`]; else a :class:`FactsError`."""
    if not (math.isfinite(seconds) and 0.0 < seconds <= MAX_RESET_AFTER):
        raise FactsError(f"{option} must be more than 0 and at most {MAX_RESET_AFTER:g} seconds, got {seconds!r}")
    return float(seconds)


def to_ticks(seconds: float) -> int:
    """``seconds`` as a whole number of ticks (1/60000 s, halves to even)."""
    return int(round(seconds * TICKS_PER_SECOND))


def clip_ticks(clip: Clip) -> np.ndarray:
    """int64 ``[frames]``: each row's time (:meth:`Clip.row_times`) in ticks."""
    return np.rint(clip.row_times() * TICKS_PER_SECOND).astype(np.int64)


def needs_resampling(row_fps: float, model_fps: float) -> bool:
    """Whether rows at ``row_fps`` are too fast to go one per frame of a ``model_fps`` model."""
    return row_fps > model_fps * (1.0 + DRIFT_TOLERANCE)


class FrameClock:
    """One stream's place on the model's frames, row by row (see the module doc).

    :meth:`place` takes each row's time in ticks and says what the row is: ``("start", 1)``
    (the first row of a segment: start from a fresh state), ``("step", k)`` (the row is ``k``
    frames after the row before: feed :func:`between`) or ``("stale", 0)``.
    """

    def __init__(self, fps: float, reset_after: float = DEFAULT_RESET_AFTER) -> None:
        self.fps = float(fps)
        self._reset_ticks = check_reset_after(reset_after) * TICKS_PER_SECOND
        self.origin: int | None = None
        self.last: int = 0
        self.frame: int = 0
        self.segments = 0

    def restart(self) -> None:
        """Start a new segment at the next row."""
        self.origin = None

    @property
    def lag(self) -> float:
        """Seconds the current row's frame runs behind its time (a stream faster than the model)."""
        if self.origin is None:
            return 0.0
        return self.frame / self.fps - (self.last - self.origin) / TICKS_PER_SECOND

    def place(self, tick: int) -> tuple[str, int]:
        """What the row at ``tick`` is; the clock moves on unless it is stale."""
        if self.origin is not None:
            dt = tick - self.last
            if abs(dt) > self._reset_ticks:
                self.origin = None
            elif dt <= 0:
                return STALE, 0
        if self.origin is None:
            self.origin, self.last, self.frame = tick, tick, 0
            self.segments += 1
            return START, 1
        nearest = math.floor((tick - self.origin) * self.fps / TICKS_PER_SECOND + 0.5 + 1e-9)
        frame = max(self.frame + 1, nearest)
        steps = frame - self.frame
        self.last, self.frame = tick, frame
        return STEP, steps


def between(prev: np.ndarray | None, x: np.ndarray, steps: int) -> np.ndarray:
    """float32 ``[steps, N]``: the frames a row ``x`` (float64 ``[N]``) feeds ``steps`` frames
    after ``prev`` (linear from it; the last is ``x``), or ``x`` alone when ``prev`` is None."""
    if prev is None:
        return x.astype(np.float32)[None]
    w = (np.arange(1, steps + 1, dtype=np.int64) / steps)[:, None]
    return (prev * (1.0 - w) + x * w).astype(np.float32)


@dataclass(frozen=True)
class RowPlan:
    """Where a take's rows land: ``frame`` (int64, each row's frame in its segment; a stale
    row's is the row before's), ``segment`` (int64, from 0) and ``stale`` (bool), per row."""

    frame: np.ndarray
    segment: np.ndarray
    stale: np.ndarray

    @property
    def n_segments(self) -> int:
        """How many segments (fresh network states) the take runs as."""
        return int(self.segment[-1]) + 1 if len(self.segment) else 0

    @property
    def n_frames(self) -> int:
        """Network frames the take runs, all segments together."""
        ends = [int(self.frame[self.segment == s].max()) + 1 for s in range(self.n_segments)]
        return sum(ends)


def plan_rows(ticks: Sequence[int] | np.ndarray, fps: float, reset_after: float = DEFAULT_RESET_AFTER) -> RowPlan:
    """The :class:`RowPlan` of rows at ``ticks`` for a ``fps`` model (the relay's
    :class:`FrameClock`, row by row, so both agree)."""
    clock = FrameClock(fps, reset_after)
    n = len(ticks)
    frame = np.zeros(n, np.int64)
    segment = np.zeros(n, np.int64)
    stale = np.zeros(n, bool)
    for i, tick in enumerate(np.asarray(ticks, np.int64).tolist()):
        kind, _ = clock.place(tick)
        stale[i] = kind == STALE
        frame[i] = clock.frame
        segment[i] = clock.segments - 1
    return RowPlan(frame, segment, stale)


def _segment_inputs(x: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """float32 ``[frames[-1] + 1, N]``: rows ``x`` (float64) on ``frames`` (0 first, increasing),
    linear in between; bit for bit what :func:`between` feeds row by row."""
    grid = np.arange(int(frames[-1]) + 1, dtype=np.int64)
    j = np.searchsorted(frames, grid, side="left")
    out = np.empty((len(grid), x.shape[1]), np.float32)
    first = j == 0
    out[first] = x[0].astype(np.float32)
    k = np.flatnonzero(~first)
    if k.size:
        hi = j[k]
        w = ((grid[k] - frames[hi - 1]) / (frames[hi] - frames[hi - 1]))[:, None]
        out[k] = (x[hi - 1] * (1.0 - w) + x[hi] * w).astype(np.float32)
    return out


def run_on_grid(
    x: np.ndarray,
    ticks: Sequence[int] | np.ndarray,
    fps: float,
    run: Callable[[np.ndarray], np.ndarray],
    reset_after: float = DEFAULT_RESET_AFTER,
) -> np.ndarray:
    """float32 ``[rows, N]``: ``run`` (float32 ``[frames, N]`` -> ``[frames, N]``, from a fresh
    state) over each segment of rows ``x`` at ``ticks``, each row's output read on its frame."""
    x64 = np.asarray(x, np.float64)
    plan = plan_rows(ticks, fps, reset_after)
    y = np.empty(x64.shape, np.float32)
    for s in range(plan.n_segments):
        rows = np.flatnonzero((plan.segment == s) & ~plan.stale)
        out = run(_segment_inputs(x64[rows], plan.frame[rows]))
        y[rows] = out[plan.frame[rows]]
    for i in np.flatnonzero(plan.stale).tolist():
        y[i] = y[i - 1]
    return y


def grid_effect(clip: Clip, fps: float, reset_after: float = DEFAULT_RESET_AFTER) -> str | None:
    """One line on what the time model does to ``clip`` for a ``fps`` model, or ``None`` when
    its rows go one per frame (or per a whole number of frames) with nothing to say."""
    if needs_resampling(clip.fps, fps):
        return (f"rows at {clip.fps:g} fps are faster than a {fps:g} fps model: facts transfer resamples the "
                f"take at its rows' real times, facts live relays it one frame per packet (slowed down)")
    plan = plan_rows(clip_ticks(clip), fps, reset_after)
    live = ~plan.stale
    steps = np.diff(plan.frame[live])[np.diff(plan.segment[live]) == 0]
    if not steps.size:
        return None
    # A take slower than the model by a ratio that is no whole number (25 fps on 60) goes
    # floor(ratio) or ceil(ratio) frames a row by its rate alone: only steps beyond that are
    # dropped frames or a slow clock.
    ratio = fps / clip.fps if clip.fps > 0 else float(np.median(steps))
    lo, hi = (round(ratio),) * 2 if abs(ratio - round(ratio)) < 0.01 else (int(np.floor(ratio)), int(np.ceil(ratio)))
    extra = int(np.sum(steps - hi, where=steps > hi))
    parts = []
    if lo != hi and np.any(steps != steps[0]):
        parts.append(f"rows at {clip.fps:g} fps go {lo} or {hi} frames apart ({ratio:.3g} a row on average)")
    if extra:
        parts.append(f"{extra} in-between frame{'s' if extra != 1 else ''} beyond {hi} a row "
                     "(dropped frames or a slow clock)")
    if plan.stale.any():
        parts.append(f"{int(plan.stale.sum())} stale rows (time not after the row before) keep the output before")
    if plan.n_segments > 1:
        parts.append(f"{plan.n_segments} segments (gaps over {reset_after:g} s start afresh)")
    if not parts:
        return None
    return (f"on a {fps:g} fps model, facts transfer and facts live alike run {plan.n_frames} network frames for "
            f"{clip.n_frames} rows, one output per row, nothing resampled: " + "; ".join(parts))
