"""The band-limited resampler: length, timing, quality on tones, and streaming properties."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facts.toolkit.errors import FactsError
from facts.toolkit.resample import (
    PASSBAND_EDGE,
    STOPBAND_DB,
    Resampler,
    design_filter,
    output_length,
    resample_audio,
)

PAIRS = [
    (48000, 16000),
    (44100, 16000),
    (22050, 16000),
    (8000, 16000),
    (16000, 48000),
    (16000, 44100),
    (16000, 22050),
    (16000, 8000),
]
# Pairs for the property tests: the common ones plus awkward ratios (997 is prime, 999/1600
# has 1600 polyphase branches, 7 and 5 Hz give very short filters).
RATE_PAIRS = PAIRS + [(997, 1000), (1000, 997), (7, 5), (5, 7), (11025, 8000), (8000, 11025),
                      (44100, 48000), (48000, 44100), (999, 1600), (1600, 999), (16000, 16000)]
RATES = sorted({r for pair in RATE_PAIRS for r in pair})
EDGE = 400  # output samples at each end, where the zero padding outside the input shows


def tone(f: float, rate: int, seconds: float = 0.12) -> np.ndarray:
    k = np.arange(int(seconds * rate))
    return np.sin(2 * np.pi * f * k / rate).astype(np.float32)


def db(rms_ratio: float) -> float:
    return 20 * np.log10(rms_ratio)


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x, dtype=np.float64))))


def fit_out(y: np.ndarray, f: float, rate: int, start: int) -> tuple[np.ndarray, float]:
    """Least-squares fit of a sinusoid at ``f``: (residual, amplitude)."""
    k = np.arange(start, start + y.size)
    basis = np.stack([np.sin(2 * np.pi * f * k / rate), np.cos(2 * np.pi * f * k / rate)], axis=1)
    coef, *_ = np.linalg.lstsq(basis, y.astype(np.float64), rcond=None)
    return y - basis @ coef, float(np.hypot(*coef))


@pytest.mark.parametrize("rate_in, rate_out", PAIRS)
def test_passband_flat_and_no_delay(rate_in: int, rate_out: int) -> None:
    f_min = min(rate_in, rate_out) / 2
    for f in (30.0, 0.31 * f_min, 0.63 * f_min, PASSBAND_EDGE * f_min):
        y = resample_audio(tone(f, rate_in), rate_in, rate_out)
        core = y[EDGE:-EDGE]
        _, amplitude = fit_out(core, f, rate_out, EDGE)
        assert abs(db(amplitude)) <= 0.1, (f, db(amplitude))
        # Sample k must be the tone at time k / rate_out: a one-sample delay would leave an
        # error near -20 dB at these frequencies, not below -70 dB.
        ideal = np.sin(2 * np.pi * f * np.arange(EDGE, EDGE + core.size) / rate_out)
        assert db(rms(core - ideal) / rms(ideal)) < -70, f


@pytest.mark.parametrize("rate_in, rate_out", [p for p in PAIRS if p[1] < p[0]])
def test_aliases_attenuated_when_downsampling(rate_in: int, rate_out: int) -> None:
    # Every tone at or above the output Nyquist must vanish: its output is all alias. The
    # first tones sit on the filter's first sidelobes, the worst place.
    nyq_out, nyq_in = rate_out / 2, rate_in / 2
    for f in np.r_[nyq_out * np.array([1.0, 1.003, 1.008, 1.02, 1.1]), np.linspace(1.2 * nyq_out, 0.99 * nyq_in, 4)]:
        x = tone(f, rate_in)
        y = resample_audio(x, rate_in, rate_out)[EDGE:-EDGE]
        assert db(rms(y) / rms(x)) <= -STOPBAND_DB, f


@pytest.mark.parametrize("rate_in, rate_out", [p for p in PAIRS if p[1] > p[0]])
def test_images_attenuated_when_upsampling(rate_in: int, rate_out: int) -> None:
    # What remains after fitting out the tone itself is the images above the input Nyquist.
    nyq_in = rate_in / 2
    for f in (500.0, 0.5 * nyq_in, 0.9 * nyq_in, 0.97 * nyq_in, 0.995 * nyq_in):
        x = tone(f, rate_in)
        y = resample_audio(x, rate_in, rate_out)[EDGE:-EDGE]
        residual, _ = fit_out(y, f, rate_out, EDGE)
        assert db(rms(residual) / rms(x)) <= -STOPBAND_DB, f


def test_sweep_through_the_passband() -> None:
    # A slow chirp from 20 Hz to 0.9 x 8 kHz through 48 k -> 16 k: the output is the chirp
    # itself sampled at k / 16000, to the design ripple.
    rate_in, rate_out, seconds, f1 = 48000, 16000, 0.5, PASSBAND_EDGE * 8000

    def chirp(rate: int) -> np.ndarray:
        t = np.arange(int(seconds * rate)) / rate
        return np.sin(2 * np.pi * (20 * t + (f1 - 20) * t**2 / (2 * seconds)))

    y = resample_audio(chirp(rate_in).astype(np.float32), rate_in, rate_out)
    ideal = chirp(rate_out)
    assert y.shape == ideal.shape
    assert db(rms((y - ideal)[EDGE:-EDGE]) / rms(ideal)) < -70


@settings(max_examples=60, deadline=None)
@given(n=st.integers(0, 10**7), rate_in=st.integers(1, 200_000), rate_out=st.integers(1, 200_000))
def test_output_length_is_python_round(n: int, rate_in: int, rate_out: int) -> None:
    assert output_length(n, rate_in, rate_out) == round(Fraction(n * rate_out, rate_in))


def signals(max_channels: int = 3, max_n: int = 1500):
    return st.tuples(st.integers(0, max_n), st.integers(0, max_channels), st.integers(0, 2**32 - 1))


def make(n: int, channels: int, seed: int) -> np.ndarray:
    """Noise ``[n]`` (channels 0) or ``[n, channels]``."""
    shape = (n,) if channels == 0 else (n, channels)
    return np.random.default_rng(seed).standard_normal(shape).astype(np.float32)


@settings(max_examples=30, deadline=None)
@given(sig=signals(), rates=st.sampled_from(RATE_PAIRS))
def test_length_dtype_shape(sig, rates: tuple[int, int]) -> None:
    rate_in, rate_out = rates
    x = make(*sig)
    y = resample_audio(x, rate_in, rate_out)
    assert y.dtype == np.float32
    assert y.shape == (output_length(x.shape[0], rate_in, rate_out),) + x.shape[1:]
    assert np.isfinite(y).all()


@settings(max_examples=25, deadline=None)
@given(
    sig=signals(max_channels=0),
    a=st.floats(-4, 4),
    b=st.floats(-4, 4),
    rates=st.sampled_from(RATE_PAIRS),
)
def test_linearity(sig, a: float, b: float, rates: tuple[int, int]) -> None:
    rate_in, rate_out = rates
    n, _, seed = sig
    x, z = make(n, 0, seed), make(n, 0, seed + 1)
    combined = resample_audio(a * x + b * z, rate_in, rate_out)
    separate = a * resample_audio(x, rate_in, rate_out) + b * resample_audio(z, rate_in, rate_out)
    np.testing.assert_allclose(combined, separate, rtol=0, atol=1e-5 * (abs(a) + abs(b) + 1))


@settings(max_examples=20, deadline=None)
@given(rates=st.sampled_from(RATE_PAIRS), level=st.floats(-2, 2))
def test_dc_gain_is_one(rates: tuple[int, int], level: float) -> None:
    rate_in, rate_out = rates
    taps, up, _ = design_filter(rate_in, rate_out)
    n = 8 * (taps.size // up) + 100  # the middle half is a filter length from both edges
    y = resample_audio(np.full(n, level, np.float32), rate_in, rate_out)
    middle = y[y.size // 4 : 3 * y.size // 4]
    np.testing.assert_allclose(middle, level, rtol=0, atol=1e-4 * abs(level) + 1e-7)


@settings(max_examples=20, deadline=None)
@given(sig=signals(), rate=st.sampled_from(RATES))
def test_identity_at_equal_rates(sig, rate: int) -> None:
    x = make(*sig).astype(np.float64)
    y = resample_audio(x, rate, rate)
    assert y.dtype == np.float32 and y is not x
    np.testing.assert_array_equal(y, x.astype(np.float32))
    r = Resampler(rate, rate)
    np.testing.assert_array_equal(np.concatenate([r.process(x[:7]), r.process(x[7:]), r.flush()]), y)


@settings(max_examples=40, deadline=None)
@given(
    sig=signals(max_n=40_000),  # long enough for several internal row blocks
    rates=st.sampled_from(RATE_PAIRS),
    cuts=st.lists(st.integers(0, 40_000), max_size=8),
)
def test_streaming_in_any_blocks_equals_one_shot(sig, rates: tuple[int, int], cuts: list[int]) -> None:
    rate_in, rate_out = rates
    x = make(*sig)
    whole = resample_audio(x, rate_in, rate_out)
    r = Resampler(rate_in, rate_out)
    bounds = [0, *sorted(c for c in cuts if c <= x.shape[0]), x.shape[0]]
    pieces = [r.process(x[a:b]) for a, b in zip(bounds, bounds[1:])] + [r.flush()]
    np.testing.assert_array_equal(np.concatenate(pieces), whole)
    # flush() resets: the same object serves a second stream identically.
    np.testing.assert_array_equal(np.concatenate([r.process(x), r.flush()]), whole)


def test_long_stream_in_small_blocks() -> None:
    # Several internal blocks, fed a few samples at a time: memory stays bounded (the buffer
    # never holds more than a block) and the output is still identical.
    x = make(300_000, 2, 9)
    whole = resample_audio(x, 44100, 16000)
    r = Resampler(44100, 16000)
    pieces = []
    for i in range(0, x.shape[0], 4999):
        pieces.append(r.process(x[i : i + 4999]))
        # What is kept: the unread part of the last block plus one row block's reach.
        plan = r._plan
        assert r._buf.shape[1] <= 4999 + plan.reach + plan.T * plan.rows_per_block
    pieces.append(r.flush())
    np.testing.assert_array_equal(np.concatenate(pieces), whole)


def test_channels_are_independent() -> None:
    x = make(5000, 3, 4)
    y = resample_audio(x, 22050, 16000)
    for ch in range(3):
        np.testing.assert_allclose(y[:, ch], resample_audio(x[:, ch], 22050, 16000), rtol=0, atol=1e-6)


def test_bad_arguments() -> None:
    for rate in (0, -16000, 16000.0, True, "16000"):
        with pytest.raises(FactsError, match="rate_in"):
            resample_audio(np.zeros(10), rate, 16000)
    with pytest.raises(FactsError, match="shape"):
        resample_audio(np.zeros((2, 2, 2)), 48000, 16000)
    r = Resampler(48000, 16000)
    r.process(np.zeros((10, 2)))
    with pytest.raises(FactsError, match="shape"):
        r.process(np.zeros(10))
    with pytest.raises(FactsError, match="simpler ratio"):
        Resampler(192_001, 192_000)
