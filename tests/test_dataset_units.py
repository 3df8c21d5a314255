"""Split, normalisation, window index and style code: the dataset building blocks."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from facts.datasets.normalise import STD_FLOOR, RunningStats
from facts.datasets.split import SplitItem, assign_splits
from facts.datasets.styles import describe_layout, encode, encode_indices, layout, one_hot
from facts.datasets.window_index import window_starts
from facts.toolkit.errors import FactsError

AXES = [("emotion", ("happy", "neutral", "sad")), ("actor", ("a1", "a2"))]


def items(n_per: int, strata=(("happy",), ("sad",), ("neutral",))) -> list[SplitItem]:
    return [SplitItem(f"{s[0]}-{k}", s, sentence=f"s{k % 4}") for s in strata for k in range(n_per)]


# --- split ---------------------------------------------------------------------------------


def test_split_is_deterministic_and_seed_dependent() -> None:
    its = items(10)
    a = assign_splits(its, val=0.2, seed=7)
    assert a == assign_splits(its, val=0.2, seed=7)
    assert a != assign_splits(its, val=0.2, seed=8)
    # Input order does not change any take's split.
    rev = assign_splits(its[::-1], val=0.2, seed=7)[::-1]
    assert rev == a


def test_split_is_stratified() -> None:
    its = items(10)
    out = assign_splits(its, val=0.2, test=0.1, seed=0)
    for stratum in ("happy", "sad", "neutral"):
        mine = [s for it, s in zip(its, out) if it.stratum == (stratum,)]
        assert mine.count("val") == 2 and mine.count("test") == 1


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.integers(1, 7), min_size=1, max_size=6), st.floats(0.0, 0.45), st.floats(0.0, 0.45), st.integers(0, 99)
)
def test_split_counts_and_every_stratum_keeps_training_data(sizes, val, test, seed) -> None:
    its = [SplitItem(f"{j}-{k}", (str(j),)) for j, n in enumerate(sizes) for k in range(n)]
    out = assign_splits(its, val=val, test=test, seed=seed)
    n = len(its)
    assert out.count("val") <= round(n * val) and out.count("test") <= round(n * test)
    for j, size in enumerate(sizes):
        mine = [s for it, s in zip(its, out) if it.stratum == (str(j),)]
        assert mine.count("val") >= int(size * val) and "train" in mine


def test_one_take_per_combination_still_gives_val_and_keeps_every_label() -> None:
    its = [SplitItem(f"{e}-{a}", (e, a)) for e in ("happy", "neutral", "sad") for a in ("a1", "a2")]
    out = assign_splits(its, val=0.2, seed=0)
    assert out.count("val") == 1
    for axis in range(2):
        for label in {it.stratum[axis] for it in its}:
            assert any(s == "train" and it.stratum[axis] == label for it, s in zip(its, out))


def test_fixed_splits_win() -> None:
    its = [SplitItem("a", ("x",), fixed="test"), *items(3)]
    assert assign_splits(its, val=0.5, seed=0)[0] == "test"


def test_holdout_sentences_keeps_sentences_together() -> None:
    its = items(8)
    out = assign_splits(its, val=0.1, test=0.1, seed=2, holdout_sentences=2)
    by_sentence: dict[str, set[str]] = {}
    for it, s in zip(its, out):
        by_sentence.setdefault(it.sentence, set()).add(s)
    assert all(len(v) == 1 for v in by_sentence.values())
    assert sorted(next(iter(v)) for v in by_sentence.values()) == ["test", "train", "train", "val"]
    half = assign_splits(its, val=0.1, seed=2, holdout_sentences=0.5)
    assert {s for it, s in zip(its, half) if s == "val"} and half.count("val") == 12


def test_split_errors() -> None:
    with pytest.raises(FactsError, match="nothing to train on"):
        assign_splits(items(2), val=0.6, test=0.4)
    with pytest.raises(FactsError, match="none left to train on"):
        assign_splits(items(2), holdout_sentences=4)
    with pytest.raises(FactsError, match="needs a sentence"):
        assign_splits([SplitItem("a", ("x",)), SplitItem("b", ("x",))], holdout_sentences=1)
    with pytest.raises(FactsError, match="no take is in the training split"):
        assign_splits([SplitItem("a", ("x",), fixed="val")])


# --- normalisation -------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(1, 40), min_size=1, max_size=8), st.floats(-1000, 1000), st.integers(0, 9))
def test_running_stats_match_numpy(lengths, shift, seed) -> None:
    rng = np.random.default_rng(seed)
    blocks = [(shift + rng.standard_normal((n, 3)) * [1.0, 0.01, 0.0]).astype(np.float32) for n in lengths]
    stats = RunningStats(3)
    for b in blocks:
        stats.update(b)
    allx = np.concatenate(blocks).astype(np.float64)
    np.testing.assert_allclose(stats.mean, allx.mean(0), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(stats.std(), allx.std(0), rtol=1e-6, atol=1e-7)
    norm = stats.normaliser()
    assert norm.std[2] == np.float32(STD_FLOOR)
    np.testing.assert_array_equal(norm.min, allx.min(0).astype(np.float32))
    np.testing.assert_allclose(norm.denormalise(norm.normalise(blocks[0])), blocks[0], rtol=1e-5, atol=1e-3)


def test_stats_need_frames() -> None:
    with pytest.raises(FactsError, match="no training frames"):
        RunningStats(2).normaliser()


# --- window index --------------------------------------------------------------------------


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(1, 50), min_size=1, max_size=8), st.integers(1, 20), st.integers(1, 5))
def test_window_starts_match_a_loop(lengths, window, stride) -> None:
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    starts, takes = window_starts(offsets, lengths, window, stride)
    expect = [(o + s, k) for k, (o, n) in enumerate(zip(offsets, lengths)) for s in range(0, n - window + 1, stride)]
    assert list(zip(starts.tolist(), takes.tolist())) == expect
    assert starts.dtype == np.int64


def test_window_index_rejects_bad_sizes() -> None:
    with pytest.raises(FactsError, match="stride"):
        window_starts(np.zeros(1), np.ones(1), 1, 0)


# --- style code ----------------------------------------------------------------------------


def test_one_hot_torch_and_numpy_agree() -> None:
    idx = np.array([[0, 1], [2, 0]])
    expect = np.array([[1, 0, 0, 0, 1], [0, 0, 1, 1, 0]], np.float32)
    np.testing.assert_array_equal(one_hot(idx, AXES), expect)
    t = one_hot(torch.from_numpy(idx), AXES)
    assert t.dtype == torch.float32 and torch.equal(t, torch.from_numpy(expect))
    with pytest.raises(FactsError, match="out of range"):
        one_hot(torch.tensor([[3, 0]]), AXES)


def test_encode_by_name() -> None:
    np.testing.assert_array_equal(encode({"emotion": "sad", "actor": "a1"}, AXES), [0, 0, 1, 1, 0])
    np.testing.assert_array_equal(encode_indices({"emotion": "sad", "actor": "a1"}, AXES), [2, 0])
    with pytest.raises(FactsError, match="unknown emotion label 'angry'; known: happy, neutral, sad"):
        encode({"emotion": "angry", "actor": "a1"}, AXES)
    with pytest.raises(FactsError, match="no label given for style axis 'actor'"):
        encode({"emotion": "sad"}, AXES)


def test_layout() -> None:
    assert layout(AXES) == {"emotion": slice(0, 3), "actor": slice(3, 5)}
    assert describe_layout(AXES) == ["emotion [0:3]: happy neutral sad", "actor [3:5]: a1 a2"]
