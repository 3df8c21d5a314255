"""Band-limited resampling between any two integer sample rates, in pure numpy.

What it offers
--------------
* :func:`resample_audio` ``(x, rate_in, rate_out)``: one-shot resampling of a float signal,
  1-D ``[n]`` or ``[n, channels]``; float32 out. Equal rates give a float32 copy.
* :class:`Resampler` ``(rate_in, rate_out)``: the same filter fed in blocks through
  :meth:`Resampler.process` and finished with :meth:`Resampler.flush`. Memory is bounded by
  the block sizes, never by the length of the stream, and the output is bit-for-bit the same
  as :func:`resample_audio` (which uses it) whatever the block sizes.
* :func:`output_length` ``(n, rate_in, rate_out)``: how many samples come out.
* :func:`design_filter` ``(rate_in, rate_out)``: the prototype filter, for inspection.

Conventions
-----------
* Length: ``n`` input samples give ``round(n * rate_out / rate_in)`` output samples, rounded
  like Python's :func:`round` (halves to even), computed exactly in integers.
* Timing: output sample ``k`` is the band-limited input evaluated at time ``k / rate_out``
  (input sample ``i`` sits at ``i / rate_in``). The filter is linear-phase and its group delay
  is removed, so there is no delay and no half-sample shift; the input is taken as zero
  outside ``[0, n)``, so the first and last few milliseconds see that edge.
* Quality (the specification the tests assert): with ``f_min = min(rate_in, rate_out) / 2``
  (the lower Nyquist frequency), tones up to ``0.9 f_min`` pass with gain within 0.1 dB of 1
  (the design ripple is below 0.001 dB), and any content at or above ``f_min`` (the aliases
  when downsampling, the images when upsampling) is attenuated by at least 80 dB. Attenuation
  is measured as ``20 log10(rms(unwanted output) / rms(input tone))`` on a full-scale tone, in
  steady state (edges excluded): for a tone above the output Nyquist the unwanted output is
  all of it; for an in-band tone it is what is left after fitting out the tone itself.

How it works
------------
With ``up / down = rate_out / rate_in`` in lowest terms, the signal is conceptually
zero-stuffed by ``up``, low-pass filtered by a Kaiser-windowed sinc (cutoff halfway through the
transition band ``[0.9 f_min, f_min]``) and kept every ``down``-th sample. Only the ``M`` taps
of one polyphase branch touch each output, so output ``k`` is a length-``M`` dot product with
branch ``(k * down + delay) mod up``. The branch pattern repeats every ``up`` outputs (``down``
inputs), so outputs are laid out as rows of ``S`` outputs consuming ``T`` inputs each, and the
rows are split into groups of adjacent outputs. A group reads an input span no longer than
``T``, so a strided view of the input (one row per output row, no copy) times a fixed banded
matrix of branch coefficients is one float32 matrix product that BLAS runs; the span a group
reads is at most a third longer than ``M``, which bounds the zeros multiplied. Products are
sized to stay on one BLAS thread (see ``_GEMM_SIZE``). On 10 minutes of 48 kHz or 44.1 kHz
audio to 16 kHz this runs 5 to 15 times faster than ``scipy.signal.resample_poly`` with the
same filter (``bench/bench_resample.py`` measures it).

Raises
------
:class:`~facts.toolkit.errors.FactsError` for rates that are not positive integers, for signals
that are not 1-D or 2-D or change channel count mid-stream, and for rate pairs whose reduced
ratio is so fine that the filter bank would not fit in memory.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache
from math import ceil, gcd, pi

import numpy as np

from .errors import FactsError

#: Fraction of the lower Nyquist frequency up to which the passband is flat.
PASSBAND_EDGE = 0.9
#: The attenuation the tests assert at and above the lower Nyquist frequency (dB).
STOPBAND_DB = 80.0
# The Kaiser length formula is approximate and the coefficients are rounded to float32; a few
# dB of design margin keeps every measured figure above STOPBAND_DB.
_DESIGN_DB = 84.0
# Larger filters (taps over all polyphase branches), or banded matrices of more coefficients,
# mean a rate ratio no real audio needs and hundreds of megabytes: refuse them with a clear
# message instead of running out of memory.
_MAX_TAPS = 1 << 23
_MAX_BANK = 1 << 24
# Outputs per row group: a group's input span exceeds the M taps by (outputs - 1) * down / up,
# kept within a third of M; more than 64 adds little to BLAS efficiency.
_MAX_GROUP = 64
_SPAN_WASTE = 1 / 3
# Multiply-adds per matrix product. OpenBLAS runs products below 4 * 65536 on one thread;
# its threads contend badly with other busy processes on a shared machine (tens of times
# slower), and at this size one thread is already at full speed.
_GEMM_SIZE = 1 << 18


def _check_rate(name: str, rate: object) -> int:
    if isinstance(rate, bool) or not isinstance(rate, (int, np.integer)) or rate <= 0:
        raise FactsError(f"{name} must be a positive whole number of samples per second, got {rate!r}")
    return int(rate)


def output_length(n: int, rate_in: int, rate_out: int) -> int:
    """Samples out for ``n`` samples in: ``round(n * rate_out / rate_in)``, halves to even."""
    rate_in, rate_out = _check_rate("rate_in", rate_in), _check_rate("rate_out", rate_out)
    q, r = divmod(int(n) * rate_out, rate_in)
    if 2 * r > rate_in or (2 * r == rate_in and q % 2 == 1):
        q += 1
    return q


_BETA = 0.1102 * (_DESIGN_DB - 8.7)  # Kaiser's beta for this attenuation
_I0_TERMS = 28  # enough for double precision up to the arguments used here (<= _BETA)


def _bessel_i0(x: np.ndarray) -> np.ndarray:
    """Modified Bessel function I0 by its power series: faster than ``np.i0`` on big arrays."""
    q = np.square(x) / 4
    total = np.ones_like(q)
    for k in range(_I0_TERMS, 0, -1):  # Horner: 1 + q/1^2 (1 + q/2^2 (1 + ...)), in place
        total *= q
        total *= 1 / (k * k)
        total += 1
    return total


def design_filter(rate_in: int, rate_out: int) -> tuple[np.ndarray, int, int]:
    """The prototype low-pass filter and the reduced ratio: ``(taps, up, down)``.

    ``taps`` (float64, odd length, symmetric) runs at ``rate_in * up`` samples per second with
    DC gain 1; the resampler scales it by ``up`` to make up for zero-stuffing.
    """
    rate_in, rate_out = _check_rate("rate_in", rate_in), _check_rate("rate_out", rate_out)
    g = gcd(rate_in, rate_out)
    up, down = rate_out // g, rate_in // g
    f_min = min(rate_in, rate_out) / 2
    fs_hi = rate_in * up
    width = (1 - PASSBAND_EDGE) * f_min / fs_hi  # transition width, cycles per sample
    order = ceil((_DESIGN_DB - 7.95) / (2.285 * 2 * pi * width))
    # At least 3 * down taps of delay keeps a block from needing inputs past what has arrived
    # for outputs beyond the final length (see Resampler.process).
    n_taps = max(order + 1, 6 * down + 1) | 1
    if n_taps > _MAX_TAPS:
        raise FactsError(
            f"resampling {rate_in} Hz to {rate_out} Hz needs a {n_taps}-tap filter (ratio {up}/{down}); "
            "choose rates with a simpler ratio"
        )
    fc = (1 + PASSBAND_EDGE) / 2 * f_min / fs_hi
    # The filter is symmetric: compute the centre tap and one side, then mirror.
    half = (n_taps - 1) // 2
    t = np.arange(half + 1, dtype=np.float64)
    window = _bessel_i0(_BETA * np.sqrt(1 - np.square(t / half))) / _bessel_i0(np.array(_BETA))
    side = 2 * fc * np.sinc(2 * fc * t) * window
    taps = np.concatenate([side[:0:-1], side])
    return taps, up, down


@dataclass(frozen=True)
class _Group:
    """Adjacent outputs ``[start, stop)`` of a row, reading ``span`` inputs from ``offset``."""

    start: int
    stop: int
    offset: int
    matrix: np.ndarray  # float32 [span, stop - start]


@dataclass(frozen=True)
class _Plan:
    """The precomputed layout: rows of ``S`` outputs, each row ``T`` inputs on from the last."""

    S: int
    T: int
    pad: int  # zeros before the first input, so every offset is >= 0
    reach: int  # inputs (padded coordinates) a row needs, counted from its base r * T
    groups: tuple[_Group, ...]
    rows_per_block: int


@lru_cache(maxsize=16)
def _plan(rate_in: int, rate_out: int) -> _Plan:
    """The layout for a rate pair (cached: callers often resample many files alike)."""
    taps, up, down = design_filter(rate_in, rate_out)
    n_taps = taps.size
    M = ceil(n_taps / up)
    bank = np.zeros(M * up, dtype=np.float64)
    bank[:n_taps] = taps * up
    # Branch p holds taps p, p + up, ...; reversed so column w multiplies input i_lo + w.
    branches = bank.reshape(M, up).T[:, ::-1]
    delay = (n_taps - 1) // 2

    per_group = max(1, min(_MAX_GROUP, int(1 + _SPAN_WASTE * M * up / down)))
    span_est = ceil((per_group - 1) * down / up) + M + 1
    c = max(ceil(per_group / up), ceil(span_est / down))
    while True:  # grow the row until every group's span fits in the row's stride
        S, T = c * up, c * down
        k = np.arange(S, dtype=np.int64)
        t = k * down + delay
        i_hi, phase = t // up, t % up
        i_lo = i_hi - M + 1
        n_groups = ceil(S / per_group)
        size = ceil(S / n_groups)
        bounds = [(a, min(a + size, S)) for a in range(0, S, size)]
        spans = [int(i_hi[b - 1] - i_lo[a] + 1) for a, b in bounds]
        if max(spans) <= T:
            break
        c += 1
    if sum(span * (b - a) for (a, b), span in zip(bounds, spans)) > _MAX_BANK:
        raise FactsError(
            f"resampling {rate_in} Hz to {rate_out} Hz needs too large a filter bank (ratio {up}/{down}); "
            "choose rates with a simpler ratio"
        )
    pad = max(0, int(-i_lo[0]))
    groups = []
    for (a, b), span in zip(bounds, spans):
        matrix = np.zeros((span, b - a), dtype=np.float32)
        rows = (i_lo[a:b] - i_lo[a])[:, None] + np.arange(M)
        cols = np.broadcast_to(np.arange(b - a)[:, None], rows.shape)
        matrix[rows, cols] = branches[phase[a:b]]
        groups.append(_Group(a, b, int(i_lo[a]) + pad, matrix))
    reach = max(g.offset + g.matrix.shape[0] for g in groups)
    rows_per_block = max(1, _GEMM_SIZE // max(g.matrix.size for g in groups))
    return _Plan(S, T, pad, reach, tuple(groups), rows_per_block)


class Resampler:
    """Streaming band-limited resampler from ``rate_in`` to ``rate_out`` samples per second.

    Feed consecutive blocks to :meth:`process` (1-D, or ``[n, channels]`` with the same
    channel count throughout) and call :meth:`flush` once at the end; concatenated, the
    returned pieces equal :func:`resample_audio` of the whole signal exactly. Output comes in
    fixed internal blocks, so a call may return nothing until enough input has arrived.
    After :meth:`flush` the object is ready for a new stream.
    """

    def __init__(self, rate_in: int, rate_out: int) -> None:
        self.rate_in = _check_rate("rate_in", rate_in)
        self.rate_out = _check_rate("rate_out", rate_out)
        self._plan = None if self.rate_in == self.rate_out else _plan(self.rate_in, self.rate_out)
        self._reset()

    def _reset(self) -> None:
        self._channels: int | None = None
        self._two_d = False
        self._n_in = 0
        self._row = 0  # next row to compute
        self._buf: np.ndarray | None = None  # float32 [channels, length], padded coordinates
        self._buf_start = 0  # padded index of _buf[:, 0]

    def _accept(self, block: np.ndarray) -> np.ndarray:
        x = np.asarray(block, dtype=np.float32)
        if x.ndim not in (1, 2):
            raise FactsError(f"audio must be [samples] or [samples, channels], got shape {x.shape}")
        channels = 1 if x.ndim == 1 else x.shape[1]
        if self._channels is None:
            self._channels, self._two_d = channels, x.ndim == 2
            if self._plan is not None:
                self._buf = np.zeros((channels, self._plan.pad), dtype=np.float32)
        elif (channels, x.ndim == 2) != (self._channels, self._two_d):
            raise FactsError(
                f"the stream started with shape [n{', ' + str(self._channels) if self._two_d else ''}] "
                f"but this block has shape {x.shape}"
            )
        return x

    def _shape(self, y: np.ndarray) -> np.ndarray:
        """Channel-first float32 ``[channels, n]`` to the caller's layout."""
        return y.T.copy() if self._two_d else y[0].copy()

    def _empty(self) -> np.ndarray:
        return np.zeros((0, self._channels) if self._two_d else (0,), dtype=np.float32)

    def process(self, block: np.ndarray) -> np.ndarray:
        """Take the next input block; return the output samples that are now complete."""
        x = self._accept(block)
        self._n_in += x.shape[0]
        if self._plan is None:
            return x.copy()
        plan = self._plan
        self._buf = np.concatenate([self._buf, x.T if x.ndim == 2 else x[None]], axis=1)
        # Rows are computed in whole blocks once every input they read has arrived; the last
        # output of such a row lies below the final length because the filter delay is at
        # least 3 * down. Whole, aligned blocks make the output independent of the caller's
        # block sizes, as every matrix product sees the same rows.
        ready = max(0, (plan.pad + self._n_in - plan.reach) // plan.T + 1 - self._row)
        y = self._rows(ready - ready % plan.rows_per_block)
        self._drop()
        return self._shape(y)

    def flush(self) -> np.ndarray:
        """Return the rest of the output (the input is zero past its end) and reset."""
        if self._channels is None:
            self._reset()
            return np.zeros(0, dtype=np.float32)
        if self._plan is None:
            tail = self._empty()
            self._reset()
            return tail
        plan = self._plan
        total = output_length(self._n_in, self.rate_in, self.rate_out)
        done = self._row * plan.S
        rows_left = max(0, ceil(total / plan.S) - self._row)
        need = (self._row + rows_left - 1) * plan.T + plan.reach - self._buf_start
        if rows_left and need > self._buf.shape[1]:
            zeros = np.zeros((self._channels, need - self._buf.shape[1]), dtype=np.float32)
            self._buf = np.concatenate([self._buf, zeros], axis=1)
        y = self._rows(rows_left)[:, : total - done]
        result = self._shape(y)
        self._reset()
        return result

    def _rows(self, n_rows: int) -> np.ndarray:
        """Compute ``n_rows`` rows from ``self._row``; return float32 ``[channels, n_rows * S]``.

        Products run over blocks of ``rows_per_block`` rows counted from row 0, the last
        block possibly shorter.
        """
        plan = self._plan
        assert plan is not None and self._buf is not None
        y = np.empty((self._channels, n_rows, plan.S), dtype=np.float32)
        base = self._row * plan.T - self._buf_start
        # The strided views below are unchecked: never let one reach past the buffer.
        assert n_rows == 0 or base + (n_rows - 1) * plan.T + plan.reach <= self._buf.shape[1]
        item = self._buf.itemsize
        blocks = range(0, n_rows, plan.rows_per_block)
        for ch in range(self._channels if n_rows else 0):
            signal = self._buf[ch]
            for g in plan.groups:
                view = np.lib.stride_tricks.as_strided(
                    signal[base + g.offset :],
                    shape=(n_rows, g.matrix.shape[0]),
                    strides=(plan.T * item, item),
                    writeable=False,
                )
                for r in blocks:
                    y[ch, r : r + plan.rows_per_block, g.start : g.stop] = view[r : r + plan.rows_per_block] @ g.matrix
        self._row += n_rows
        return y.reshape(self._channels, n_rows * plan.S)

    def _drop(self) -> None:
        """Forget input that no future row reads (everything before the next row's base)."""
        cut = self._row * self._plan.T - self._buf_start
        if cut > 0:
            self._buf = self._buf[:, cut:].copy()
            self._buf_start += cut


def resample_audio(x: np.ndarray, rate_in: int, rate_out: int, source: str | os.PathLike[str] | None = None
                   ) -> np.ndarray:
    """Resample ``x`` (``[n]`` or ``[n, channels]``) from ``rate_in`` to ``rate_out`` Hz.

    Returns float32 with ``output_length(n, rate_in, rate_out)`` samples (see the module
    docstring for timing and quality). Equal rates return a float32 copy. Work proceeds in
    blocks through :class:`Resampler`, so memory beyond input and output stays bounded.
    ``source``, the file the audio came from, names it in errors (a rate no filter serves).
    """
    x = np.asarray(x)
    if x.ndim not in (1, 2):
        raise FactsError(f"audio must be [samples] or [samples, channels], got shape {x.shape}")
    try:
        resampler = Resampler(rate_in, rate_out)
    except FactsError as e:
        if source is None:
            raise
        raise FactsError(f"{source}: {e}") from None
    if resampler.rate_in == resampler.rate_out:
        return np.array(x, dtype=np.float32)
    y = np.empty((output_length(x.shape[0], rate_in, rate_out),) + x.shape[1:], dtype=np.float32)
    pos = 0

    def put(piece: np.ndarray) -> None:
        nonlocal pos
        y[pos : pos + piece.shape[0]] = piece
        pos += piece.shape[0]

    step = 1 << 18
    put(resampler.process(x[:step]))
    for i in range(step, x.shape[0], step):
        put(resampler.process(x[i : i + step]))
    put(resampler.flush())
    return y
