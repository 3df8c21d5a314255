"""The unpaired baselines, the content metrics and the paired shares, on small arrays with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from facts.evaluation.baselines import BASELINES, StyleStats
from facts.evaluation.metrics import (
    closures_kept,
    jaw_column,
    mouth_correlation,
    pearson,
)
from facts.evaluation.paired import (
    BaselineShares,
    PairedTake,
    baseline_shares,
    explained_share,
    held_out_groups,
)
from facts.statistics.fit import StyleStatistics
from facts.synth.timewarp import Warp
from facts.toolkit.errors import FactsError


def _stats(takes, n_axes: int = 1) -> StyleStats:
    axes = [(f"a{i}", tuple(str(v) for v in range(3))) for i in range(n_axes)]
    width = takes[0][1].shape[1]
    return StyleStats(StyleStatistics.fit(takes, [f"c{i}" for i in range(width)], "custom", 60.0, axes))


def _two_styles() -> StyleStats:
    # style (0,): mean 1, sd 1 (values 0 and 2); style (1,): mean 10, sd 2 (values 8 and 12)
    a = np.array([[0.0, 5.0], [2.0, 5.0]])
    b = np.array([[8.0, 5.0], [12.0, 7.0]])
    return _stats([((0,), a), ((1,), b)])


def test_mean_shift_and_moment_matching_known_answers() -> None:
    stats = _two_styles()
    x = np.array([[1.0, 5.0], [2.0, 5.5]])
    np.testing.assert_allclose(stats.output("mean_shift", x, (0,), (1,)), [[10.0, 6.0], [11.0, 6.5]])
    np.testing.assert_allclose(stats.output("mean_shift", x + 9, (1,), (0,)), [[1.0, 13.0], [2.0, 13.5]])
    # (x - 1) / 1 * 2 + 10 on control 0; control 1 is constant in style 0, so it is shifted (+1)
    np.testing.assert_allclose(stats.output("moment_matching", x, (0,), (1,)), [[10.0, 6.0], [12.0, 6.5]])
    # clipped to each control's training range [0, 12] and [5, 7] (and the input's own span)
    np.testing.assert_allclose(stats.output("moment_matching", np.array([[3.0, 9.0]]), (0,), (1,)), [[12.0, 9.0]])
    out = stats.outputs(np.array([[1.0, 5.0]]), (0,), (1,))
    assert set(out) == set(BASELINES) and out["mean_shift"].dtype == np.float32
    np.testing.assert_allclose(out["mean_shift"], [[10.0, 6.0]])


def test_baselines_fall_back_to_each_changed_axis() -> None:
    # two axes; style (1, 1) never occurs in training, so the changed axis's pooled moments are used
    takes = [((0, 0), np.array([[0.0], [2.0]])), ((1, 0), np.array([[4.0], [8.0]])),
             ((0, 1), np.array([[10.0], [10.0]]))]
    stats = _stats(takes, n_axes=2)
    # axis 0 label 0 pools (0,0) and (0,1): values 0 2 10 10, mean 5.5; label 1: mean 6
    np.testing.assert_allclose(stats.output("mean_shift", np.zeros((1, 1)), (0, 1), (1, 1)), [[0.5]])
    # the combination (0, 0) -> (1, 0) was seen: its own moments, mean 1 -> 6
    np.testing.assert_allclose(stats.output("mean_shift", np.zeros((1, 1)), (0, 0), (1, 0)), [[5.0]])
    assert np.array_equal(stats.output("mean_shift", np.ones((1, 1)), (0, 0), (0, 0)), np.ones((1, 1), np.float32))
    unseen = _stats([((0, 0), np.ones((2, 1))), ((0, 1), np.zeros((2, 1)))], n_axes=2)
    assert unseen.output("mean_shift", np.ones((1, 1)), (0, 0), (1, 0)) is None
    assert set(unseen.outputs(np.ones((1, 1)), (0, 0), (1, 0))) == {"unchanged"}
    with pytest.raises(FactsError, match="no training frames"):
        _stats([((0,), np.zeros((0, 1)))])
    with pytest.raises(FactsError, match="unknown baseline"):
        stats.output("magic", np.zeros((1, 1)), (0, 0), (1, 0))


def test_content_metrics_known_answers() -> None:
    t = np.linspace(0, 1, 50)
    assert pearson(t, 3 * t + 1) == pytest.approx(1.0)
    assert pearson(t, -t) == pytest.approx(-1.0)
    assert pearson(np.ones(50), t) is None  # nothing to keep
    assert pearson(t, np.full(50, 0.2)) == 0.0  # the motion was erased
    x = np.stack([t, np.sin(7 * t), np.full(50, 0.3)], axis=1)
    y = np.stack([2 * t, -np.sin(7 * t), np.zeros(50)], axis=1)
    # the third control does not move in the input: the mean is over the first two only
    assert mouth_correlation(x, y, [0, 1, 2]) == pytest.approx(0.0, abs=1e-12)
    assert mouth_correlation(x, y, [2]) is None
    held = np.stack([2 * t, np.full(50, 0.1), t], axis=1)  # the second control held still by the output
    assert mouth_correlation(x, held, [0, 1]) == pytest.approx(0.5)  # a still output counts 0
    assert mouth_correlation(x, held, [0, 1], still_outputs=False) == pytest.approx(1.0)  # or is left out
    # a model's float32 output held at a value float32 cannot hold exactly is still, not moving by rounding
    long = np.linspace(0, 1, 1000)
    x_long = np.stack([long, np.sin(7 * long)], axis=1)
    held32 = np.stack([2 * long, np.full(1000, 0.1)], axis=1).astype(np.float32)
    assert np.std(held32[:, 1]) > 0
    assert mouth_correlation(x_long, held32, [0, 1], still_outputs=False) == pytest.approx(1.0)
    gap_in = np.array([0.001, 0.002, 0.010, 0.001, 0.02])
    gap_out = np.array([0.001, 0.005, 0.001, 0.0029, 0.02])
    assert closures_kept(gap_in, gap_out) == (2, 3)
    assert jaw_column(["mouthClose", "jawOpen"]) == 1 and jaw_column(["CTRL_expressions_jawOpen"]) == 0
    assert jaw_column(["browInnerUp"]) is None
    assert jaw_column(["brow_raiser", "jaw_open"]) == 1 and jaw_column(["JAW_OPEN"]) == 0
    assert jaw_column(["jawOpenness", "mouthJawOpenLeft"]) is None


def _identity_warp(n: int, group: str) -> Warp:
    d = n / 60.0
    return Warp(np.array([0.0, d]), np.array([0.0, d]), 60.0, d, d, group)


def test_baseline_shares_separate_offsets_from_content() -> None:
    """A pure offset style is explained fully by the mean shift; a scaled one only partly."""
    rng = np.random.default_rng(0)
    takes = []
    for g in range(8):
        content = rng.uniform(0.2, 0.8, (60, 2))
        offset = content + np.array([0.1, 0.0])
        scaled = 0.5 + 2.0 * (content - 0.5)
        for style, v in (((0,), content), ((1,), offset), ((2,), scaled)):
            takes.append(PairedTake(f"s{g}_{style[0]}", f"s{g}", style, v, _identity_warp(60, f"s{g}")))
    held = held_out_groups((t.group for t in takes), every=4)
    assert held == {"s0", "s4"}
    offsets_only = [t for t in takes if t.style[0] < 2]
    r = baseline_shares(offsets_only, held, n_axes=1, mouth=[0])
    assert r.pairs == 2 * 2 and r.frames == 4 * 60
    # float32 outputs, and a few held-out frames clipped to the training range
    assert r.explained("mean_shift") == pytest.approx(1.0, abs=1e-3)
    assert r.face["unchanged"] == pytest.approx(0.05)  # 0.1 on one of two controls
    r3 = baseline_shares(takes, held, n_axes=1, mouth=[0])
    assert r3.explained("mean_shift") < 0.9 and r3.explained("moment_matching") > r3.explained("mean_shift")
    assert isinstance(r3, BaselineShares) and r3.mouth["unchanged"] > 0
    assert explained_share(0.3, 1.0) == pytest.approx(0.7)
    with pytest.raises(FactsError):
        explained_share(0.0, 0.0)
    with pytest.raises(FactsError, match="held-out"):
        baseline_shares(takes, set(), n_axes=1)
