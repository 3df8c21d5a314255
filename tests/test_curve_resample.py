"""Curve resampling: the frame-time convention, exact identity, common rates to 60."""

from __future__ import annotations

import math

import numpy as np
import pytest

from facts.toolkit.clip import Clip
from facts.toolkit.curve_resample import output_frames, resample_clip, resample_curves
from facts.toolkit.errors import FactsError


@pytest.mark.parametrize("fps_in", [24.0, 25.0, 29.97, 30.0, 50.0, 59.94, 60.0])
def test_common_rates_to_60_follow_the_frame_time_convention(fps_in):
    n = 97
    times = np.arange(n) / fps_in
    values = np.stack([times, np.sin(times)], axis=1).astype(np.float32)
    out = resample_curves(values, fps_in, 60.0)
    m = math.floor(n * 60.0 / fps_in + 0.5)  # halves round up
    assert out.shape == (m, 2) and out.dtype == np.float32
    assert abs(m / 60.0 - n / fps_in) <= 0.5 / 60.0  # same duration, to half an output frame
    t_out = np.arange(m) / 60.0
    # column 0 is time itself: linear interpolation reproduces it, holding after the last frame
    assert np.allclose(out[:, 0], np.minimum(t_out, times[-1]), atol=1e-6)
    assert np.allclose(out[:, 1], np.interp(t_out, times, values[:, 1]), atol=1e-6)


def test_equal_rates_copy_exactly():
    rng = np.random.default_rng(1)
    v = rng.standard_normal((20, 3)).astype(np.float32)
    out = resample_curves(v, 30.0, 30.0)
    assert np.array_equal(out, v) and out is not v
    clip = Clip(v, ("a", "b", "c"), 30.0, "01:00:00:00", None, {"llf_timecodes": tuple("x" * 20)})
    same = resample_clip(clip, 30)
    assert np.array_equal(same.values, v) and same.extras == clip.extras


def test_halving_picks_every_other_frame_exactly():
    v = np.random.default_rng(2).random((10, 2)).astype(np.float32)
    assert np.array_equal(resample_curves(v, 60.0, 30.0), v[::2])
    assert np.array_equal(resample_curves(v[::2], 30.0, 60.0)[::2], v[::2])


def test_clip_changes_rate_keeps_start_and_drops_row_extras():
    clip = Clip(np.zeros((30, 1), np.float32), ("a",), 30.0, "01:00:00:00", None, {"llf_timecodes": ("t",) * 30})
    out = resample_clip(clip, 60)
    assert out.fps == 60.0 and out.n_frames == 60 and out.duration == clip.duration
    assert out.start_timecode == "01:00:00:00" and out.extras == {}


def test_n_out_and_errors():
    v = np.ones((5, 1), np.float32)
    assert resample_curves(v, 30, 60, n_out=3).shape == (3, 1)
    assert output_frames(1, 30, 24) == 1
    with pytest.raises(FactsError, match="positive"):
        resample_curves(v, 0, 60)
    with pytest.raises(FactsError, match="frames"):
        resample_curves(np.zeros((0, 1)), 30, 60)
