"""Train/val/test splits by take, stratified over style, deterministic for a seed.

Splitting is per take, never per window: windows of one take in two splits would leak. The
rules, in order:

1. a manifest ``split`` column value fixes that take's split;
2. with ``holdout_sentences`` (a count ``N >= 1`` or a fraction ``0 < f < 1`` of the distinct
   sentences), the split is by sentence: every take of a held-out sentence goes to val (and
   to test, sentence by sentence in proportion to ``val : test`` when ``test > 0``), all
   other takes to train;
3. otherwise takes are grouped by their style labels (the stratum: every chosen axis's
   label) and each stratum gives ``floor(n * fraction)`` takes to val, then to test; the
   remainders are then handed out, largest fractional part first, to reach
   ``round(N * fraction)`` overall. The floors never take a stratum's last training take,
   and a remainder takes it only when each of its labels keeps a training take elsewhere:
   every label of every axis is always trained on (a small corpus with one take per style
   combination still gets a validation take).

Every shuffle draws from ``numpy.random.default_rng(seed)`` over inputs in sorted order, so
the same manifest, options and seed give the same split. Raises :class:`FactsError` for bad
fractions, a sentence hold-out without sentences, or an empty training split.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from facts.toolkit.errors import FactsError

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class SplitItem:
    """What a split decision looks at for one take."""

    take: str
    stratum: tuple[str, ...]
    sentence: str | None = None
    fixed: str | None = None


def _check_fractions(val: float, test: float) -> None:
    for name, f in (("val", val), ("test", test)):
        if not (0.0 <= f < 1.0):
            raise FactsError(f"--{name} must be a fraction in [0, 1), got {f}")
    if val + test >= 1.0:
        raise FactsError(f"--val {val} and --test {test} leave nothing to train on")


def _holdout_count(holdout: float, n_sentences: int) -> int:
    if holdout >= 1:
        if holdout != int(holdout):
            raise FactsError(f"--holdout-sentences must be a whole count or a fraction below 1, got {holdout}")
        count = int(holdout)
    elif holdout > 0:
        count = max(1, round(holdout * n_sentences))
    else:
        raise FactsError(f"--holdout-sentences must be positive, got {holdout}")
    if count >= n_sentences:
        raise FactsError(
            f"--holdout-sentences {holdout} holds out {count} of {n_sentences} sentences: none left to train on"
        )
    return count


def _by_sentence(
    items: Sequence[SplitItem], free: list[int], val: float, test: float, holdout: float, rng: np.random.Generator
) -> dict[int, str]:
    missing = [i for i in free if items[i].sentence is None]
    if missing:
        raise FactsError(
            f"--holdout-sentences needs a sentence for every take; take {items[missing[0]].take!r} has none"
        )
    sentences = sorted({items[i].sentence for i in free})
    count = _holdout_count(holdout, len(sentences))
    held = [sentences[j] for j in rng.permutation(len(sentences))[:count]]
    n_test = 0 if test == 0 else (count if val == 0 else round(count * test / (val + test)))
    target = {s: ("test" if k < n_test else "val") for k, s in enumerate(held)}
    return {i: target.get(items[i].sentence, "train") for i in free}


def _stratified(
    items: Sequence[SplitItem], free: list[int], val: float, test: float, rng: np.random.Generator
) -> dict[int, str]:
    strata: dict[tuple[str, ...], list[int]] = {}
    for i in sorted(free, key=lambda i: items[i].take):
        strata.setdefault(items[i].stratum, []).append(i)
    keys = sorted(strata)
    order = {k: [strata[k][j] for j in rng.permutation(len(strata[k]))] for k in keys}
    left = {k: len(strata[k]) for k in keys}  # takes of the stratum still in train
    label_left = Counter((a, label) for k in keys for a, label in enumerate(k) for _ in strata[k])

    def give(k: tuple[str, ...]) -> None:
        left[k] -= 1
        for a, label in enumerate(k):
            label_left[(a, label)] -= 1

    out: dict[int, str] = {}
    for name, frac in (("val", val), ("test", test)):
        if frac == 0:
            continue
        start = {k: len(strata[k]) - left[k] for k in keys}
        for k in keys:
            for _ in range(min(math.floor(len(strata[k]) * frac), left[k] - 1)):
                give(k)
        extra = round(len(free) * frac) - sum(len(strata[k]) - left[k] - start[k] for k in keys)
        spare = {k: len(strata[k]) * frac - (len(strata[k]) - left[k] - start[k]) for k in keys}
        ties = rng.permutation(len(keys))
        # Largest fractional part first; ties broken by the seeded permutation.
        for j in sorted(range(len(keys)), key=lambda j: (-spare[keys[j]], ties[j])):
            if extra <= 0:
                break
            k = keys[j]
            # A stratum's last training take may go only if each of its labels keeps another.
            if left[k] > 1 or (left[k] == 1 and all(label_left[(a, lab)] > 1 for a, lab in enumerate(k))):
                give(k)
                extra -= 1
        for k in keys:
            for i in order[k][start[k] : len(strata[k]) - left[k]]:
                out[i] = name
    for k in keys:
        for i in order[k][len(strata[k]) - left[k] :]:
            out[i] = "train"
    return out


def assign_splits(
    items: Sequence[SplitItem],
    *,
    val: float = 0.1,
    test: float = 0.0,
    seed: int = 0,
    holdout_sentences: float | None = None,
) -> list[str]:
    """The split (``train``/``val``/``test``) of each item, in input order."""
    _check_fractions(val, test)
    rng = np.random.default_rng(seed)
    fixed = {i: it.fixed for i, it in enumerate(items) if it.fixed is not None}
    for i, s in fixed.items():
        if s not in SPLITS:
            raise FactsError(f"take {items[i].take!r}: split {s!r} is not one of {', '.join(SPLITS)}")
    free = [i for i in range(len(items)) if i not in fixed]
    if holdout_sentences is not None and free:
        chosen = _by_sentence(items, free, val, test, holdout_sentences, rng)
    else:
        chosen = _stratified(items, free, val, test, rng)
    result = [fixed.get(i) or chosen[i] for i in range(len(items))]
    if "train" not in result:
        raise FactsError(f"no take is in the training split ({len(items)} takes, --val {val}, --test {test})")
    return result
