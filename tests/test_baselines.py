"""The unpaired baselines, the content metrics and the paired shares, on small arrays with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from facts.evaluation.baselines import StyleStats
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
from facts.synth.timewarp import Warp
from facts.toolkit.errors import FactsError


def _two_styles() -> StyleStats:
    # style (0,): mean 1, sd 1 (values 0 and 2); style (1,): mean 10, sd 2 (values 8 and 12)
    a = np.array([[0.0, 5.0], [2.0, 5.0]])
    b = np.array([[8.0, 5.0], [12.0, 7.0]])
    return StyleStats([((0,), a), ((1,), b)], n_axes=1)


def test_mean_shift_and_moment_matching_known_answers() -> None:
    stats = _two_styles()
    np.testing.assert_allclose(stats.mean_shift((0,), (1,)), [9.0, 1.0])
    np.testing.assert_allclose(stats.mean_shift((1,), (0,)), [-9.0, -1.0])
    # (x - 1) / 1 * 2 + 10 on control 0; control 1 is constant in style 0, so it is shifted (+1)
    y = stats.moment_match(np.array([[1.0, 5.0], [2.0, 5.5]]), (0,), (1,))
    np.testing.assert_allclose(y, [[10.0, 6.0], [12.0, 6.5]])
    # clipped to each control's training range [0, 12] and [5, 7]
    np.testing.assert_allclose(stats.moment_match(np.array([[3.0, 9.0]]), (0,), (1,)), [[12.0, 7.0]])
    out = stats.outputs(np.array([[1.0, 5.0]]), (0,), (1,))
    assert set(out) == {"unchanged", "mean_shift", "moment_matching"} and out["mean_shift"].dtype == np.float32
    np.testing.assert_allclose(out["mean_shift"], [[10.0, 6.0]])


def test_baselines_fall_back_to_each_changed_axis() -> None:
    # two axes; style (1, 1) never occurs in training, so its axes' pooled moments are used
    takes = [((0, 0), np.array([[0.0], [2.0]])), ((1, 0), np.array([[4.0], [8.0]])),
             ((0, 1), np.array([[10.0], [10.0]]))]
    stats = StyleStats(takes, n_axes=2)
    # axis 0: label 0 pools (0,0) and (0,1): values 0 2 10 10, mean 5.5; label 1: mean 6
    # axis 1: label 0 pools (0,0) and (1,0): mean 3.5; label 1: mean 10
    np.testing.assert_allclose(stats.mean_shift((0, 0), (1, 1)), [0.5 + 6.5])
    assert stats.mean_shift((0, 0), (0, 0)) == pytest.approx([0.0])
    assert stats.moment_match(np.zeros((1, 1)), (0, 0), (1, 1)) is not None
    unseen = StyleStats([((0, 0), np.ones((2, 1)))], n_axes=2)
    assert unseen.mean_shift((0, 0), (1, 0)) is None and unseen.moment_match(np.ones((1, 1)), (0, 0), (1, 0)) is None
    assert set(unseen.outputs(np.ones((1, 1)), (0, 0), (1, 0))) == {"unchanged"}
    with pytest.raises(FactsError, match="no training frames"):
        StyleStats([], n_axes=1)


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
    gap_in = np.array([0.001, 0.002, 0.010, 0.001, 0.02])
    gap_out = np.array([0.001, 0.005, 0.001, 0.0029, 0.02])
    assert closures_kept(gap_in, gap_out) == (2, 3)
    assert jaw_column(["mouthClose", "jawOpen"]) == 1 and jaw_column(["CTRL_expressions_jawOpen"]) == 0
    assert jaw_column(["browInnerUp"]) is None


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
    assert r.explained("mean_shift") == pytest.approx(1.0, abs=1e-5)  # float32 outputs
    assert r.face["unchanged"] == pytest.approx(0.05)  # 0.1 on one of two controls
    r3 = baseline_shares(takes, held, n_axes=1, mouth=[0])
    assert r3.explained("mean_shift") < 0.9 and r3.explained("moment_matching") > r3.explained("mean_shift")
    assert isinstance(r3, BaselineShares) and r3.mouth["unchanged"] > 0
    assert explained_share(0.3, 1.0) == pytest.approx(0.7)
    with pytest.raises(FactsError):
        explained_share(0.0, 0.0)
    with pytest.raises(FactsError, match="held-out"):
        baseline_shares(takes, set(), n_axes=1)
