"""Unpaired baselines of style transfer, estimated on a training split: what a model must beat.

The baselines are the statistical transfer methods of :mod:`facts.statistics.methods`, exactly as
``facts transfer --method`` runs them (clipped the same way, closure-safe when a lip-gap model is
given), so each has one definition. For a take ``x [T, N]`` sent from style ``source`` to style
``target`` (label index tuples, one per axis):

- ``unchanged``: ``x`` itself;
- ``mean_shift``: the mean offset, ``x + mu_t - mu_s``;
- ``moment_matching``: ``(x - mu_s) / sd_s * sd_t + mu_t`` per control;
- ``spectral_matching``: the motion reshaped to the target style's mean power spectrum, then
  moment matching.

The styles' whole label combinations are used when both occur in training, else the changed
axes' labels pooled over the others. :class:`StyleStats` gives every baseline's output for one
take (:meth:`StyleStats.outputs`); :func:`take_baselines` does so for a take of a dataset store by
name.

Raises :class:`~facts.toolkit.errors.FactsError` for an unknown take or label, or an empty
training split.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from facts.statistics.closure import LipGapModel
from facts.statistics.fit import StyleStatistics
from facts.statistics.methods import transfer_by_indices
from facts.toolkit.errors import FactsError

#: The baselines, and the statistical method each is.
BASELINES: tuple[str, ...] = ("unchanged", "mean_shift", "moment_matching", "spectral_matching")
METHOD_OF: dict[str, str] = {"mean_shift": "offset", "moment_matching": "moments", "spectral_matching": "spectral"}


class StyleStats:
    """The baselines of one training split's statistics (see the module doc)."""

    def __init__(self, statistics: StyleStatistics) -> None:
        self.statistics = statistics

    @classmethod
    def from_store(cls, store, split: str = "train", lip_gap: LipGapModel | None = None) -> StyleStats:
        """The baselines of a dataset store's ``split``; with ``lip_gap``, closure-safe."""
        return cls(StyleStatistics.from_store(store, split).with_lip_gap(lip_gap))

    def _styles(self, source: Sequence[int], target: Sequence[int]) -> tuple[dict[int, int], dict[int, int]] | None:
        src = {a: int(v) for a, v in enumerate(source)}
        tgt = {a: int(v) for a, v in enumerate(target)}
        changed = [a for a in src if src[a] != tgt[a]]
        stats = self.statistics
        if not all(stats.seen({a: src[a]}) and stats.seen({a: tgt[a]}) for a in changed):
            return None
        return src, tgt

    def output(self, name: str, x: np.ndarray, source: Sequence[int], target: Sequence[int],
               reference: tuple[np.ndarray, Mapping[str, str]] | None = None) -> np.ndarray | None:
        """Baseline ``name``'s output (float32 ``[T, N]``) for ``x`` sent from ``source`` to ``target``,
        relative to a ``reference`` take's performer (its frames and style by name) when given;
        None for a style the training split never saw."""
        if name == "unchanged":
            return np.asarray(x, np.float32)
        if name not in METHOD_OF:
            raise FactsError(f"unknown baseline {name!r}; baselines: {', '.join(BASELINES)}")
        styles = self._styles(source, target)
        if styles is None:
            return None
        frames, style = (None, None) if reference is None else (reference[0], self.statistics.indices(reference[1]))
        return transfer_by_indices(x, self.statistics, styles[0], styles[1], METHOD_OF[name], frames, style)

    def outputs(self, x: np.ndarray, source: Sequence[int], target: Sequence[int],
                reference: tuple[np.ndarray, Mapping[str, str]] | None = None) -> dict[str, np.ndarray]:
        """Every baseline's output (float32 ``[T, N]``) for ``x`` sent from ``source`` to ``target``
        (relative to ``reference``'s performer, as :meth:`output`).

        Keys are :data:`BASELINES`; one whose styles were not seen in training is left out.
        """
        out = {}
        for name in BASELINES:
            y = self.output(name, x, source, target, reference)
            if y is not None:
                out[name] = y
        return out


def take_baselines(store, take: str, target: dict[str, str], stats: StyleStats | None = None) -> dict[str, np.ndarray]:
    """The baselines' outputs for take ``take`` of a dataset store sent to style ``target``.

    ``target`` maps style axis names to labels (axes left out keep the take's own label);
    ``stats`` defaults to :meth:`StyleStats.from_store` of the store's training split.
    """
    takes = store.takes
    names = list(takes.take)
    if take not in names:
        raise FactsError(f"{store.path}: no take {take!r}")
    row = names.index(take)
    source = [int(v) for v in takes.styles[row]]
    goal = list(source)
    axes = [(n, list(labels)) for n, labels in store.style_axes]
    for name, label in target.items():
        known = [a for a, (n, _) in enumerate(axes) if n == name]
        if not known:
            raise FactsError(f"{store.path}: no style axis {name!r}; axes: {', '.join(n for n, _ in axes)}")
        labels = axes[known[0]][1]
        if label not in labels:
            raise FactsError(f"{store.path}: style axis {name!r} has no label {label!r}; labels: {', '.join(labels)}")
        goal[known[0]] = labels.index(label)
    stats = stats or StyleStats.from_store(store)
    lo = int(takes.offset[row])
    return stats.outputs(np.asarray(store.frames[lo : lo + int(takes.length[row])], np.float32), source, goal)
