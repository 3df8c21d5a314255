"""Timed phones -> aligned take: the sampling convention, silence policy and error cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facts.phonemes.aligned import LOG_FLOOR, read_aligned, write_aligned
from facts.phonemes.inventory import load_inventory
from facts.phonemes.phone_intervals import PhoneInterval, aligned_from_intervals, frame_tokens, token_lookup
from facts.phonemes.viseme_map import token_visemes
from facts.phonemes.visemes import SIL, VISEMES
from facts.toolkit.errors import FactsError

INV = load_inventory()
IDX = token_lookup(INV)
VIS = token_visemes(INV.tokens)


def _iv(start: float, end: float, ipa: str | None) -> PhoneInterval:
    return PhoneInterval(start, end, None if ipa is None else IDX[ipa], ipa or "sil")


def _take(intervals, n, fps):
    return aligned_from_intervals(intervals, np.arange(n) / fps, fps, INV, "test", {"why": "unit test"})


def test_half_open_intervals_and_silence_outside():
    # fps 10: frames at 0.0, 0.1, ..., 0.5; the boundary frame 0.1 belongs to the later phone.
    take = _take([_iv(0.0, 0.1, "p"), _iv(0.1, 0.3, "ɑː"), _iv(0.3, 0.35, None)], 6, 10.0)
    argmax = take.phoneme_logprobs.argmax(axis=1)
    assert list(argmax) == [IDX["p"], IDX["ɑː"], IDX["ɑː"], INV.blank, INV.blank, INV.blank]
    assert [VISEMES[v] for v in take.viseme_ids()] == ["p", "a", "a", "sil", "sil", "sil"]


def test_unit_mass_and_floor():
    take = _take([_iv(0.0, 0.2, "m")], 4, 10.0)
    lp = take.phoneme_logprobs
    assert lp.shape == (4, len(INV.tokens))
    assert np.all((lp == 0.0) | (lp == LOG_FLOOR))
    assert np.all((lp == 0.0).sum(axis=1) == 1)
    assert lp[0, IDX["m"]] == 0.0 and lp[3, INV.blank] == 0.0
    assert np.array_equal(take.viseme_probs.sum(axis=1), np.ones(4, np.float32))
    assert take.viseme_probs[0, VIS[IDX["m"]]] == 1.0 and take.viseme_probs[3, SIL] == 1.0
    assert take.phone_source == "test" and take.provenance == {"why": "unit test"}


def test_frame_times_within_eps_of_a_boundary_count_as_on_it():
    ivs = [_iv(0.0, 0.3, "s"), _iv(0.3, 0.6, "ʃ")]
    times = np.array([0.1 * 3, 0.3 - 5e-10, 0.3 - 1e-6])  # 0.30000000000000004, just under, clearly under
    assert list(frame_tokens(ivs, times)) == [IDX["ʃ"], IDX["ʃ"], IDX["s"]]


def test_frames_at_arbitrary_times_and_unsorted_input():
    ivs = [_iv(0.5, 1.0, "f"), _iv(0.0, 0.5, "v")]
    take = aligned_from_intervals(ivs, np.array([0.25, 0.75, 1.5, -0.1]), 2.0, INV, "t", {})
    assert list(take.phoneme_logprobs.argmax(axis=1)) == [IDX["v"], IDX["f"], INV.blank, INV.blank]


def test_no_intervals_is_all_silence():
    take = _take([], 3, 30.0)
    assert np.all(take.viseme_ids() == SIL)


def test_round_trip_through_the_aligned_file(tmp_path):
    take = _take([_iv(0.0, 0.05, "b"), _iv(0.05, 0.1, "iː")], 6, 60.0)
    back = read_aligned(write_aligned(tmp_path / "a.npz", take))
    assert np.array_equal(back.phoneme_logprobs, take.phoneme_logprobs)
    assert np.array_equal(back.viseme_probs, take.viseme_probs)
    assert back.tokens == INV.tokens and back.fps == 60.0


def test_overlap_is_an_error_naming_both():
    with pytest.raises(FactsError, match=r"overlap: 'p' 0\.000\.\.0\.200 s and 'm' 0\.100\.\.0\.300 s"):
        _take([_iv(0.0, 0.2, "p"), _iv(0.1, 0.3, "m")], 3, 10.0)


def test_bad_token_and_bad_times():
    with pytest.raises(FactsError, match="outside the 392-token inventory"):
        _take([PhoneInterval(0.0, 0.1, 392, "X")], 2, 10.0)
    with pytest.raises(FactsError, match="before it starts"):
        PhoneInterval(0.2, 0.1, 4, "n")
    with pytest.raises(FactsError, match="non-finite"):
        PhoneInterval(0.0, float("nan"), 4, "n")
    with pytest.raises(FactsError, match="non-empty 1-D"):
        aligned_from_intervals([], np.array([]), 30.0, INV, "t", {})
    with pytest.raises(FactsError, match="positive"):
        aligned_from_intervals([], np.zeros(2), 0.0, INV, "t", {})


@st.composite
def _tilings(draw):
    n = draw(st.integers(0, 8))
    cuts = sorted(draw(st.lists(st.integers(0, 200), min_size=n + 1, max_size=n + 1)))
    phones = [IDX[t] for t in ("p", "t", "k", "s", "ʃ", "ɑː", "iː", "uː")]
    ivs = []
    for a, b in zip(cuts, cuts[1:]):
        token = draw(st.one_of(st.none(), st.sampled_from(phones)))
        ivs.append(PhoneInterval(a / 100, b / 100, token, "x"))
    return ivs


@settings(max_examples=60, deadline=None)
@given(_tilings(), st.sampled_from([24.0, 30.0, 60.0]))
def test_matches_a_direct_lookup(ivs, fps):
    times = np.arange(int(2.2 * fps)) / fps
    take = aligned_from_intervals(ivs, times, fps, INV, "t", {})
    for i, t in enumerate(times):
        hits = [iv for iv in ivs if iv.start <= t + 1e-9 and t < iv.end - 1e-9 and iv.token is not None]
        expect = hits[0].token if hits else INV.blank
        assert take.phoneme_logprobs[i].argmax() == expect
        assert take.viseme_ids()[i] == (VIS[expect] if hits else SIL)
