"""Ground-truth comparisons on a paired corpus (``facts synth``) and their trivial baselines.

In a paired corpus every sentence exists in every style (the dataset's ``pair_group``), and
each take's warp maps its frames to the sentence's canonical time
(:mod:`facts.synth.timewarp`). :class:`Pairs` finds, for a take and a target style, the true
take in that style and the frame of it that corresponds to each source frame, at the
dataset's frame rate: ``round(fps * to_take_b(to_canonical_a(i / fps)))``.

:class:`MeanShift` is the second baseline: the source plus the mean per-control difference
between the target style and the source style, estimated on the training split (the full
style combination when both occur in training, else the changed axis alone).

Warps come from the manifest the dataset was built from (``meta.json``'s ``manifest``); a
dataset without pair groups or warps has no pairs (:attr:`Pairs.available` is False).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from facts.toolkit.errors import FactsError


class Pairs:
    """Paired takes of a dataset store (see the module doc)."""

    def __init__(self, store) -> None:  # noqa: ANN001 - a facts.datasets.store.DatasetStore
        self.store = store
        self.fps = store.fps
        self._warps: dict[str, Path] = {}
        self._cache: dict[str, object] = {}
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

    def _warp(self, take: str):  # noqa: ANN202 - facts.synth.timewarp.Warp
        if take not in self._cache:
            from facts.synth.timewarp import read_warp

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


class MeanShift:
    """Per-style mean controls of the training split, for the mean-difference baseline."""

    def __init__(self, store) -> None:  # noqa: ANN001
        takes = store.takes
        rows = takes.in_split("train")
        self.axes = store.style_axes
        self.n_controls = len(store.control_names)
        self._combo: dict[tuple[int, ...], np.ndarray] = {}
        self._axis: dict[tuple[int, int], np.ndarray] = {}
        sums: dict[tuple[int, ...], tuple[np.ndarray, int]] = {}
        for r in rows:
            lo, n = int(takes.offset[r]), int(takes.length[r])
            key = tuple(int(v) for v in takes.styles[r])
            s, c = sums.get(key, (np.zeros(self.n_controls), 0))
            sums[key] = (s + np.asarray(store.frames[lo : lo + n], np.float64).sum(0), c + n)
        self._combo = {k: s / c for k, (s, c) in sums.items()}
        for a, (_, labels) in enumerate(self.axes):
            for j in range(len(labels)):
                parts = [(s, c) for k, (s, c) in sums.items() if k[a] == j]
                if parts:
                    self._axis[(a, j)] = sum(s for s, _ in parts) / sum(c for _, c in parts)

    def shift(self, source: np.ndarray, target: np.ndarray) -> np.ndarray | None:
        """Mean difference target - source style, float64 ``[N]`` (None: a style unseen in training)."""
        ks, kt = tuple(int(v) for v in source), tuple(int(v) for v in target)
        if ks in self._combo and kt in self._combo:
            return self._combo[kt] - self._combo[ks]
        total = None
        for a in range(len(self.axes)):
            if ks[a] == kt[a]:
                continue
            lo, hi = self._axis.get((a, ks[a])), self._axis.get((a, kt[a]))
            if lo is None or hi is None:
                return None
            total = (hi - lo) if total is None else total + (hi - lo)
        return total if total is not None else np.zeros(self.n_controls)
