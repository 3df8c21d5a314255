"""50 Hz recogniser frames -> animation frames: the time convention and interpolation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facts.phonemes.aligned import LOG_FLOOR
from facts.phonemes.frame_align import (
    animation_frame_times,
    interpolate_rows,
    logprobs_at,
    n_recogniser_frames,
    recogniser_frame_times,
    visemes_at,
)


def test_frame_bookkeeping():
    assert n_recogniser_frames(16000) == 49
    assert n_recogniser_frames(399) == 0 and n_recogniser_frames(400) == 1 and n_recogniser_frames(719) == 1
    assert n_recogniser_frames(720) == 2


def test_frame_times_are_window_centres():
    t = recogniser_frame_times(3)
    np.testing.assert_allclose(t, [0.0125, 0.0325, 0.0525])
    np.testing.assert_allclose(animation_frame_times(3, 60), [0, 1 / 60, 2 / 60])


def test_a_step_lands_at_the_window_centre():
    # a one-hot change between frames 4 and 5 crosses 0.5 halfway between their centres
    v = np.zeros((10, 2), np.float32)
    v[:5, 0] = 1
    v[5:, 1] = 1
    mid = (recogniser_frame_times(10)[4] + recogniser_frame_times(10)[5]) / 2
    out = interpolate_rows(v, recogniser_frame_times(10), np.array([mid, 0.0, 1.0]))
    np.testing.assert_allclose(out[0], [0.5, 0.5], atol=1e-6)
    np.testing.assert_allclose(out[1], [1, 0])  # before the first centre: held
    np.testing.assert_allclose(out[2], [0, 1])  # after the last: held


def test_linear_between_frames():
    v = np.array([[0.0], [2.0], [4.0]], np.float32)
    t = recogniser_frame_times(3)
    out = interpolate_rows(v, t, np.array([0.0125 + 0.005, 0.0325 + 0.015]))
    np.testing.assert_allclose(out[:, 0], [0.5, 3.5], atol=1e-6)


def test_logprobs_are_renormalised_and_floored():
    rng = np.random.default_rng(1)
    lp = rng.normal(size=(30, 7)).astype(np.float32)
    lp -= np.log(np.exp(lp).sum(axis=1, keepdims=True))
    lp[:, 3] = -200.0
    out = logprobs_at(lp, animation_frame_times(40, 60), blank=0)
    assert out.shape == (40, 7)
    np.testing.assert_allclose(np.exp(out).sum(axis=1), 1.0, atol=1e-5)
    assert out.min() >= LOG_FLOOR


def test_zero_recogniser_frames_give_blank_and_sil():
    lp = logprobs_at(np.zeros((0, 5), np.float32), animation_frame_times(3, 30), blank=0)
    assert (lp[:, 0] == 0).all() and (lp[:, 1:] == LOG_FLOOR).all()
    vis = visemes_at(np.zeros((0, 16), np.float32), animation_frame_times(3, 30))
    assert (vis[:, 0] == 1).all()


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 60), st.sampled_from([24.0, 25.0, 30.0, 59.94, 60.0]), st.integers(0, 2**31))
def test_viseme_rows_stay_normalised(n_src, fps, seed):
    rng = np.random.default_rng(seed)
    p = rng.random((n_src, 16)).astype(np.float32)
    p /= p.sum(axis=1, keepdims=True)
    out = visemes_at(p, animation_frame_times(int(n_src * fps / 50) + 2, fps))
    np.testing.assert_allclose(out.sum(axis=1), 1.0, atol=1e-5)
    assert (out >= 0).all()


def test_shape_mismatch():
    with pytest.raises(Exception, match="cannot interpolate"):
        interpolate_rows(np.zeros((3, 2)), np.zeros(4), np.zeros(1))
