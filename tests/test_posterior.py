"""Blank-frame policies on constructed CTC log-probabilities."""

from __future__ import annotations

import numpy as np
import pytest

from facts.phonemes.posterior import PosteriorOptions, frame_energy_db, viseme_posterior
from facts.phonemes.visemes import viseme_index
from facts.toolkit.errors import FactsError

# A toy inventory: 0 blank, 1 <s> (sil), 2 "p" -> p, 3 "a" -> a, 4 "i" -> i, 5 "m" -> p.
IDS = np.array([0, 0, viseme_index("p"), viseme_index("a"), viseme_index("i"), viseme_index("p")])
P, A, IY = viseme_index("p"), viseme_index("a"), viseme_index("i")


def peaky(frames: int, spikes: dict[int, int], floor: float = -12.0) -> np.ndarray:
    """Log-probs: blank almost certain except one-token spikes at the given frames."""
    lp = np.full((frames, len(IDS)), floor)
    lp[:, 0] = np.log1p(-np.exp(floor) * (len(IDS) - 1))
    for f, tok in spikes.items():
        lp[f] = floor
        lp[f, tok] = np.log1p(-np.exp(floor) * (len(IDS) - 1))
    return lp


def test_naive_argmax_is_mostly_blank_but_hold_fills_it():
    lp = peaky(20, {2: 3, 8: 4})
    assert (lp.argmax(axis=1) == 0).sum() == 18
    out = viseme_posterior(lp, IDS, 0, PosteriorOptions("hold", hold_s=0.1, silence_db=None))
    am = out.argmax(axis=1)
    assert list(am[:2]) == [0, 0]  # before the first spike: sil
    assert list(am[2:8]) == [A] * 6  # the spike and 5 held frames (0.1 s at 50 Hz)
    assert list(am[8:14]) == [IY] * 6
    assert list(am[14:]) == [0] * 6  # beyond the gap limit: sil
    np.testing.assert_allclose(out.sum(axis=1), 1.0, atol=1e-6)


def test_hold_stops_at_silence_floor():
    lp = peaky(10, {1: 2})
    energy = np.array([-20.0] * 4 + [-90.0] * 6)
    out = viseme_posterior(lp, IDS, 0, PosteriorOptions("hold", hold_s=1.0, silence_db=-60.0), energy)
    assert list(out.argmax(axis=1)) == [0, P, P, P] + [0] * 6


def test_spike_distribution_is_renormalised_over_phones():
    lp = peaky(3, {1: 3})
    lp[1, 2] = lp[1, 3]  # p and a equally likely on the spike
    lp[1, 0] = -30.0
    out = viseme_posterior(lp, IDS, 0, PosteriorOptions("hold", silence_db=None))
    np.testing.assert_allclose(out[1, [P, A]], [0.5, 0.5], atol=1e-4)
    np.testing.assert_allclose(out[2], out[1])


def test_renorm_drops_blank_mass_everywhere():
    lp = peaky(6, {3: 4})
    lp[1, 5] = -2.0  # some "m" mass on a blank-argmax frame
    out = viseme_posterior(lp, IDS, 0, PosteriorOptions("renorm"))
    assert out[1].argmax() == P and out[1, P] > 0.99
    assert out[3].argmax() == IY
    # frames with equal small phone mass spread it evenly over the phone visemes
    np.testing.assert_allclose(out[0, [P, A, IY]], [2 / 5, 1 / 5, 1 / 5], atol=1e-6)
    np.testing.assert_allclose(out[0, 0], 1 / 5, atol=1e-6)  # <s> is sil


def test_renorm_without_phone_mass_is_sil():
    lp = np.full((4, len(IDS)), -60.0)
    lp[:, 0] = 0.0
    out = viseme_posterior(lp, IDS, 0, PosteriorOptions("renorm"))
    np.testing.assert_array_equal(out.argmax(axis=1), 0)
    np.testing.assert_allclose(out[:, 0], 1.0)


def test_zero_frames_and_bad_inputs():
    assert viseme_posterior(np.zeros((0, 6)), IDS, 0).shape == (0, 16)
    with pytest.raises(FactsError, match="unknown blank policy"):
        PosteriorOptions("argmax")
    with pytest.raises(FactsError, match=r"\[frames, 6\]"):
        viseme_posterior(np.zeros((3, 5)), IDS, 0)


def test_frame_energy_matches_direct_rms():
    rng = np.random.default_rng(0)
    x = rng.normal(0, 0.1, 16000).astype(np.float32)
    x[8000:] = 0.0
    n = (len(x) - 400) // 320 + 1
    e = frame_energy_db(x, n, block=7)
    direct = [10 * np.log10(max(np.mean(x[320 * k : 320 * k + 400].astype(np.float64) ** 2), 1e-20)) for k in range(n)]
    np.testing.assert_allclose(e, direct, atol=1e-6)
    assert e[0] == pytest.approx(-20.0, abs=0.5) and e[-1] == -200.0


def test_blockwise_distribution_matches_one_block():
    from facts.phonemes.posterior import _phone_distribution

    rng = np.random.default_rng(3)
    lp = rng.normal(size=(11, len(IDS)))
    lp -= np.log(np.exp(lp).sum(axis=1, keepdims=True))
    np.testing.assert_allclose(_phone_distribution(lp, IDS, 0, block=2), _phone_distribution(lp, IDS, 0), atol=1e-12)
