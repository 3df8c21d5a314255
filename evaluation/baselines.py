"""Unpaired baselines of style transfer, estimated on a training split: what a model must beat.

:class:`StyleStats` holds, per style (a tuple of label indices, one per style axis) and per
control, the mean and standard deviation of the training frames, and each control's training
range. From them, for a take ``x [T, N]`` in style ``source`` sent to style ``target``:

- ``unchanged``: ``x`` itself;
- ``mean_shift``: ``x + mu_t - mu_s``, the mean per-control difference between the styles;
- ``moment_matching``: ``(x - mu_s) / sd_s * sd_t + mu_t`` per control, clipped to the
  control's training range (a control constant in the source style is shifted, not scaled).

Both use the full style combination when source and target both occur in training, else
each changed axis alone (pooled over the other axes' labels): the mean shift adds the
axes' differences, the moment matching maps axis after axis. A style neither way seen in
training has no baseline (``None``). :meth:`StyleStats.outputs` gives every baseline's output
for one take; :func:`take_baselines` does so for a take of a dataset store by name.

Raises :class:`~facts.toolkit.errors.FactsError` for an unknown take or label, or an empty
training split.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from facts.toolkit.errors import FactsError

BASELINES: tuple[str, ...] = ("unchanged", "mean_shift", "moment_matching")
_MIN_SD = 1e-6  # below this a control counts as constant in a style


@dataclass(frozen=True)
class Moments:
    """Per-control mean and standard deviation ``[N]`` of some frames, and how many."""

    mean: np.ndarray
    sd: np.ndarray
    frames: int


class _Acc:
    """Running sums for :class:`Moments`."""

    def __init__(self, n: int) -> None:
        self.s = np.zeros(n)
        self.s2 = np.zeros(n)
        self.n = 0

    def add(self, other: _Acc) -> None:
        self.s += other.s
        self.s2 += other.s2
        self.n += other.n

    def moments(self) -> Moments:
        mean = self.s / self.n
        return Moments(mean, np.sqrt(np.maximum(self.s2 / self.n - mean * mean, 0.0)), self.n)


class StyleStats:
    """Per-style moments of training frames and the baselines built from them (see the module doc)."""

    def __init__(self, takes: Iterable[tuple[Sequence[int], np.ndarray]], n_axes: int) -> None:
        """``takes``: ``(style labels [A], frames [T, N])`` of every training take."""
        acc: dict[tuple[int, ...], _Acc] = {}
        lo = hi = None
        for style, frames in takes:
            x = np.asarray(frames, np.float64)
            if not len(x):
                continue
            key = tuple(int(v) for v in style)
            a = acc.setdefault(key, _Acc(x.shape[1]))
            a.s += x.sum(0)
            a.s2 += (x * x).sum(0)
            a.n += len(x)
            lo = x.min(0) if lo is None else np.minimum(lo, x.min(0))
            hi = x.max(0) if hi is None else np.maximum(hi, x.max(0))
        if lo is None or hi is None:
            raise FactsError("no training frames to estimate the baselines from")
        self.n_axes = n_axes
        self.low, self.high = lo, hi
        self.combo: dict[tuple[int, ...], Moments] = {k: a.moments() for k, a in acc.items()}
        self.axis: dict[tuple[int, int], Moments] = {}
        for ax in range(n_axes):
            for label in sorted({k[ax] for k in acc}):
                pooled = _Acc(len(lo))
                for k, a in acc.items():
                    if k[ax] == label:
                        pooled.add(a)
                self.axis[(ax, label)] = pooled.moments()

    @classmethod
    def from_store(cls, store, split: str = "train") -> StyleStats:
        """The moments of a dataset store's ``split`` (raw control units)."""
        takes = store.takes
        rows = takes.in_split(split)
        if len(rows) == 0:
            raise FactsError(f"{store.path}: the {split} split has no takes to estimate the baselines from")
        spans = ((r, int(takes.offset[r]), int(takes.length[r])) for r in rows)
        return cls(((takes.styles[r], store.frames[lo : lo + n]) for r, lo, n in spans), len(store.style_axes))

    def _pairs(self, source: Sequence[int], target: Sequence[int]) -> list[tuple[Moments, Moments]] | None:
        """(source, target) moments to map through: the combination, else one per changed axis."""
        ks, kt = tuple(int(v) for v in source), tuple(int(v) for v in target)
        if ks in self.combo and kt in self.combo:
            return [(self.combo[ks], self.combo[kt])]
        out = []
        for a in range(self.n_axes):
            if ks[a] == kt[a]:
                continue
            m_s, m_t = self.axis.get((a, ks[a])), self.axis.get((a, kt[a]))
            if m_s is None or m_t is None:
                return None
            out.append((m_s, m_t))
        return out

    def mean_shift(self, source: Sequence[int], target: Sequence[int]) -> np.ndarray | None:
        """Mean difference target - source style, float64 ``[N]`` (None: a style unseen in training)."""
        pairs = self._pairs(source, target)
        if pairs is None:
            return None
        return sum((t.mean - s.mean for s, t in pairs), np.zeros(len(self.low)))

    def moment_match(self, x: np.ndarray, source: Sequence[int], target: Sequence[int]) -> np.ndarray | None:
        """``x [T, N]`` mapped from ``source``'s moments to ``target``'s, clipped to the training range."""
        pairs = self._pairs(source, target)
        if pairs is None:
            return None
        y = np.asarray(x, np.float64)
        for s, t in pairs:
            scale = np.where(s.sd > _MIN_SD, t.sd / np.maximum(s.sd, _MIN_SD), 1.0)
            y = (y - s.mean) * scale + t.mean
        return np.clip(y, self.low, self.high)

    def outputs(self, x: np.ndarray, source: Sequence[int], target: Sequence[int]) -> dict[str, np.ndarray]:
        """Every baseline's output (float32 ``[T, N]``) for ``x`` sent from ``source`` to ``target``.

        Keys are :data:`BASELINES`; one whose styles were not seen in training is left out.
        """
        x = np.asarray(x, np.float32)
        out = {"unchanged": x}
        delta = self.mean_shift(source, target)
        if delta is not None:
            out["mean_shift"] = (x + delta).astype(np.float32)
        mm = self.moment_match(x, source, target)
        if mm is not None:
            out["moment_matching"] = mm.astype(np.float32)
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
