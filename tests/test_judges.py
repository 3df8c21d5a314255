"""The statistical style judges: what each family can and cannot see."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facts.devkit.signals import ar_noise
from facts.evaluation.judges import StatisticalJudge, features, reference_features
from facts.toolkit.errors import FactsError

FPS = 60.0


def takes(seed: int, kind: str) -> list[tuple[int, np.ndarray]]:
    """Four takes of two styles that differ only in ``kind``: ``level`` (offset) or ``pace`` (dynamics)."""
    rng = np.random.default_rng(seed)
    out = []
    for label in (0, 1, 0, 1):
        if kind == "level":
            x = 0.3 + 0.2 * label + 0.05 * ar_noise(rng, 600, 4, 0.9)
        else:
            x = 0.3 + 0.05 * ar_noise(rng, 600, 4, (0.97, 0.5)[label])
        out.append((label, x))
    return out


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**16), offset=st.floats(-2, 2), gain=st.floats(0.1, 10))
def test_motion_features_ignore_offsets_and_gains(seed: int, offset: float, gain: float) -> None:
    x = 0.5 + 0.1 * ar_noise(np.random.default_rng(seed), 240, 3, 0.8)
    for family in ("dynamics", "spectrum"):
        assert np.allclose(features(x, FPS, family), features(offset + gain * x, FPS, family), atol=1e-6)


def test_the_spectrum_features_put_a_sine_in_its_band() -> None:
    t = np.arange(180) / FPS
    x = np.stack([np.sin(2 * np.pi * 1.0 * t), np.sin(2 * np.pi * 5.0 * t), np.zeros_like(t)], axis=1)
    f = features(x, FPS, "spectrum").reshape(3, 6, 3)  # windows, (4 bands, |v|/sd v, turns a second), controls
    assert np.allclose(f[:, :4, 0], [1, 0, 0, 0], atol=1e-9) and np.allclose(f[:, :4, 1], [0, 0, 1, 0], atol=1e-9)
    assert np.allclose(f[:, 4, 0], 2 * np.sqrt(2) / np.pi, atol=0.01)  # a sine's mean |v| over its spread
    # the velocity turns twice a cycle (counted over the window's 58 velocity steps, scaled to a second)
    assert np.allclose(f[:, 5, 0], 2.0, atol=0.1) and np.allclose(f[:, 5, 1], 10.0, atol=0.4)
    assert np.all(f[:, :, 2] == 0)  # a still control


def test_a_still_control_gives_zeros() -> None:
    x = np.zeros((120, 2))
    x[:, 1] = np.sin(np.arange(120) / 5)
    f = features(x, FPS, "dynamics").reshape(2, 4, 2)  # windows, (ac2, ac6, ac15, velocity), controls
    assert np.all(f[:, :, 0] == 0) and np.all(f[:, 0, 1] > 0.9)


def test_each_family_sees_its_own_kind_of_style() -> None:
    labels = ("a", "b")
    for kind, sees, blind in (("level", "levels", "dynamics"), ("level", "levels", "spectrum"),
                              ("pace", "dynamics", None), ("pace", "spectrum", None)):
        train, held = takes(0, kind), takes(1, kind)
        judge = StatisticalJudge.fit(train, labels, FPS, sees)
        assert [judge.judge(x) for _, x in held] == [labels[y] for y, _ in held]
        if blind:
            p = StatisticalJudge.fit(train, labels, FPS, blind)
            # an offset cannot move the dynamics judge: it is right on about half the held-out windows' takes
            right = sum(p.judge(x) == labels[y] for y, x in held)
            assert right <= 3


def test_a_reference_reads_the_style_and_not_the_performer() -> None:
    rng = np.random.default_rng(2)
    rows, refs = [], []
    for performer in (0.0, 0.4):  # the second performer's face sits higher than the first's style gap
        ref = performer + 0.3 + 0.05 * ar_noise(rng, 600, 4, 0.9)
        for label in (0, 1):
            rows.append((label, performer + 0.3 + 0.1 * label + 0.05 * ar_noise(rng, 600, 4, 0.9)))
            refs.append(reference_features([ref], FPS, "levels"))
    judge = StatisticalJudge.fit(rows, ("a", "b"), FPS, "levels", refs)
    newcomer = 0.8
    ref = reference_features([newcomer + 0.3 + 0.05 * ar_noise(rng, 600, 4, 0.9)], FPS, "levels")
    for label in (0, 1):
        x = newcomer + 0.3 + 0.1 * label + 0.05 * ar_noise(rng, 600, 4, 0.9)
        assert judge.judge(x, ref) == ("a", "b")[label]
    with pytest.raises(FactsError, match="relative to a performer reference"):
        judge.judge(x)


def test_too_little_to_fit_on_is_one_line() -> None:
    with pytest.raises(FactsError, match="at least two labels"):
        StatisticalJudge.fit([(0, np.zeros((120, 2)))], ("a", "b"), FPS, "levels")
    judge = StatisticalJudge.fit(takes(0, "level"), ("a", "b"), FPS, "levels")
    with pytest.raises(FactsError, match="shorter than one judge window"):
        judge.judge(np.zeros((30, 4)))
    with pytest.raises(FactsError, match="unknown judge family"):
        features(np.zeros((120, 2)), FPS, "vibes")


def test_a_control_that_barely_varies_in_training_cannot_decide_a_take() -> None:
    # A tongue at rest in every training take, off by a hair more in one style's (a spread of 1e-7 that
    # tells the styles apart): one held-out take moving it by a thousandth must not outweigh the levels.
    rng = np.random.default_rng(3)
    train = [(y, np.concatenate([x, 0.01 + 2e-7 * y + 1e-8 * rng.standard_normal((len(x), 1))], axis=1))
             for y, x in takes(0, "level")]
    judge = StatisticalJudge.fit(train, ("a", "b"), FPS, "levels")
    for y, x in takes(1, "level"):
        at_rest = np.full((len(x), 1), 0.01 + 2e-7 * y)
        moved = np.full((len(x), 1), 0.01 + 1e-3 * (1 - 2 * y))
        assert judge.judge(np.concatenate([x, at_rest], axis=1)) == ("a", "b")[y]
        assert judge.judge(np.concatenate([x, moved], axis=1)) == ("a", "b")[y]
