"""Ground-truth comparisons on a paired corpus (``facts synth``) and how much of them a baseline explains.

In a paired corpus every sentence exists in every style (the dataset's ``pair_group``), and
each take's warp maps its frames to the sentence's canonical time
(:mod:`facts.synth.timewarp`). :class:`Pairs` finds, for a take of a dataset store and a
target style, the true take in that style and the frame of it that corresponds to each source
frame, at the dataset's frame rate: ``round(fps * to_take_b(to_canonical_a(i / fps)))``.
Warps come from the manifest the dataset was built from (``meta.json``'s ``manifest``); a
dataset without pair groups or warps has no pairs (:attr:`Pairs.available` is False).

How hard a corpus is for the unpaired baselines (:mod:`facts.evaluation.baselines`), straight
from a `facts synth` manifest: :func:`read_paired_corpus` reads its takes (the rig's ARKit-52
controls), and :func:`baseline_shares` estimates the baselines on the training sentences and
measures, over frame-matched pairs of the held-out sentences that differ on one style axis,
each baseline's mean absolute error to the true take; :meth:`BaselineShares.explained` is the
share of the paired (target - source) difference a baseline explains,
``1 - err(baseline) / err(unchanged input)``. Raises
:class:`~facts.toolkit.errors.FactsError` for a corpus without pairs or held-out sentences.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facts.statistics.fit import StyleStatistics
from facts.synth.timewarp import Warp, corresponding_frames, read_warp
from facts.toolkit.arkit import ARKIT_52
from facts.toolkit.errors import FactsError
from facts.toolkit.rigs import mouth_indices

from .baselines import BASELINES, StyleStats


class Pairs:
    """Paired takes of a dataset store (see the module doc)."""

    def __init__(self, store) -> None:
        self.store = store
        self.fps = store.fps
        self._warps: dict[str, Path] = {}
        self._cache: dict[str, Warp] = {}
        self._by_key: dict[tuple[str, tuple[int, ...]], int] = {}
        takes = store.takes
        for i, group in enumerate(takes.pair_group):
            if group:
                self._by_key[(group, tuple(int(v) for v in takes.styles[i]))] = i
        manifest = (store.meta.get("manifest") or {}).get("path")
        if manifest and Path(manifest).is_file() and self._by_key:
            from facts.toolkit.manifest import read_manifest

            for row in read_manifest(manifest).rows:
                if row.warp is not None and Path(row.warp).is_file():
                    self._warps[row.take] = Path(row.warp)
        self.available = bool(self._by_key) and any(t in self._warps for t in takes.take)

    def partner(self, row: int, target: np.ndarray) -> int | None:
        """Take-table row of take ``row``'s sentence in style ``target [A]`` (None if absent)."""
        group = self.store.takes.pair_group[row]
        if not group:
            return None
        return self._by_key.get((group, tuple(int(v) for v in target)))

    def _warp(self, take: str) -> Warp:
        if take not in self._cache:
            self._cache[take] = read_warp(self._warps[take])
        return self._cache[take]

    def frames(self, row: int, other: int) -> np.ndarray | None:
        """For each frame of take ``row``, the corresponding frame of take ``other`` (None: no warps)."""
        takes = self.store.takes
        a, b = takes.take[row], takes.take[other]
        if a not in self._warps or b not in self._warps:
            return None
        wa, wb = self._warp(a), self._warp(b)
        if wa.pair_group != wb.pair_group:
            raise FactsError(f"takes {a} and {b} share a pair group in the dataset but not in their warps")
        t = np.arange(int(takes.length[row])) / self.fps
        idx = np.rint(wb.to_take(wa.to_canonical(t)) * self.fps).astype(np.int64)
        return np.clip(idx, 0, int(takes.length[other]) - 1)


@dataclass(frozen=True, eq=False)
class PairedTake:
    """One take of a paired corpus: its sentence group, style labels, values ``[T, N]`` and warp."""

    take: str
    group: str
    style: tuple[int, ...]
    values: np.ndarray
    warp: Warp


@dataclass(frozen=True)
class PairedCorpus:
    """The takes of a paired corpus, their control names and style axes ``(name, labels)``."""

    takes: list[PairedTake]
    names: tuple[str, ...]
    axes: list[tuple[str, tuple[str, ...]]]


def read_paired_corpus(manifest: str | os.PathLike[str]) -> PairedCorpus:
    """The takes of a `facts synth` manifest, ARKit-52 controls only (the rig's, as datasets keep them)."""
    from facts.toolkit.formats import read_clip
    from facts.toolkit.manifest import read_manifest

    m = read_manifest(manifest)
    rows = [r for r in m.rows if r.pair_group and r.warp is not None]
    if not rows:
        raise FactsError(f"{manifest}: no takes with a pair group and a warp (not a facts synth corpus?)")
    axes = [(a, tuple(sorted({r.styles[a] for r in rows}))) for a in m.style_axes]
    spelled = {n.lower(): n for n in ARKIT_52}
    takes, names = [], None
    for r in rows:
        clip = read_clip(r.animation)
        cols = [i for i, n in enumerate(clip.names) if n.lower() in spelled]
        these = tuple(spelled[clip.names[i].lower()] for i in cols)
        if names is None:
            names = these
        elif these != names:
            raise FactsError(f"{r.animation}: its controls differ from the corpus's first take's")
        style = tuple(labels.index(r.styles[a]) for a, labels in axes)
        takes.append(PairedTake(r.take, r.pair_group, style, clip.values[:, cols], read_warp(r.warp)))
    return PairedCorpus(takes, names or (), axes)


def held_out_groups(groups: Iterable[str], every: int = 4) -> set[str]:
    """Every ``every``-th sentence group (sorted; the first is held out), for a sentence-level split."""
    ordered = sorted(set(groups))
    return set(ordered[::every])


def explained_share(error: float, unchanged_error: float) -> float:
    """``1 - error / unchanged_error``: the share of the paired difference a baseline explains."""
    if unchanged_error <= 0:
        raise FactsError("the unchanged input already equals the truth: no difference to explain")
    return 1.0 - error / unchanged_error


@dataclass(frozen=True)
class BaselineShares:
    """Mean absolute errors to the true take (whole face, mouth) per baseline, over ``pairs``."""

    pairs: int
    frames: int
    face: dict[str, float]
    mouth: dict[str, float]

    def explained(self, baseline: str, part: str = "face") -> float:
        """The share of the paired difference ``baseline`` explains (``part``: face or mouth)."""
        err = self.face if part == "face" else self.mouth
        return explained_share(err[baseline], err["unchanged"])


def _statistics(takes: Sequence[PairedTake], n_axes: int, fps: float = 60.0) -> StyleStatistics:
    """The style statistics of ``takes`` (labels named by their index, controls by their column)."""
    width = np.asarray(takes[0].values).shape[1]
    axes = [(f"axis{a}", tuple(str(i) for i in range(1 + max(int(t.style[a]) for t in takes)))) for a in range(n_axes)]
    return StyleStatistics.fit(((t.style, t.values) for t in takes), [f"c{i}" for i in range(width)], "custom", fps,
                               axes)


def baseline_shares(
    takes: Sequence[PairedTake], held_out: set[str], n_axes: int, mouth: Sequence[int] | None = None
) -> BaselineShares:
    """Baseline errors on the ``held_out`` groups' pairs, baselines estimated on the other groups.

    A pair is two takes of one group whose styles differ on exactly one axis (both
    directions), frames matched through their warps; ``mouth`` are the mouth columns.
    """
    train = [t for t in takes if t.group not in held_out]
    test = [t for t in takes if t.group in held_out]
    if not train or not test:
        raise FactsError(f"need takes both in and out of the held-out groups, got {len(train)} and {len(test)}")
    stats = StyleStats(_statistics(train, n_axes))
    by_group: dict[str, list[PairedTake]] = {}
    for t in test:
        by_group.setdefault(t.group, []).append(t)
    face = {b: 0.0 for b in BASELINES}
    mouth_sum = {b: 0.0 for b in BASELINES}
    pairs = frames = 0
    for group in by_group.values():
        for a in group:
            for b in group:
                if sum(x != y for x, y in zip(a.style, b.style)) != 1:
                    continue
                truth = np.asarray(b.values, np.float64)[corresponding_frames(a.warp, b.warp)]
                outs = stats.outputs(a.values, a.style, b.style)
                for name in BASELINES:
                    err = np.abs(np.asarray(outs[name], np.float64) - truth)
                    face[name] += float(err.mean(1).sum())
                    if mouth is not None:
                        mouth_sum[name] += float(err[:, list(mouth)].mean(1).sum())
                pairs += 1
                frames += len(truth)
    if not pairs:
        raise FactsError("no held-out pairs: the corpus needs takes of one sentence in several styles")
    return BaselineShares(
        pairs, frames, {b: v / frames for b, v in face.items()},
        {b: v / frames for b, v in mouth_sum.items()} if mouth is not None else {},
    )


def corpus_shares(manifest: str | os.PathLike[str], every: int = 4) -> BaselineShares:
    """:func:`baseline_shares` of a `facts synth` corpus, every ``every``-th sentence held out."""
    corpus = read_paired_corpus(manifest)
    held = held_out_groups((t.group for t in corpus.takes), every)
    return baseline_shares(corpus.takes, held, len(corpus.axes), mouth_indices("arkit", corpus.names))
