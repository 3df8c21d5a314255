"""The evaluation's style judges: the statistical ones fitted on a training split, and E at take level.

:class:`SplitJudges` fits, for every style axis of a dataset, one :class:`~facts.evaluation.judges.
StatisticalJudge` per feature family (``levels``, ``dynamics``, ``spectrum``) on the training split's takes only.
When the dataset has a performer axis (named ``actor``, ``performer``, ``speaker`` or ``person``),
the judges of the other axes read each take relative to its performer: the mean features of that
performer's training takes are taken off, so a judge tells the emotion and not who performs it.
With a ``reference_style`` (e.g. emotion=neutral) the reference of a training take is its
performer's takes in that style (every training take's, without a performer axis), and
:meth:`SplitJudges.use_reference` gives the judged takes one reference of their own: a take of
their performer in that style, for a performer the training never saw.

:func:`take_label` turns E's per-window predictions into one label per take (the most frequent),
so that E and the statistical judges count the same thing: transfers judged the target style.

Raises :class:`~facts.toolkit.errors.FactsError` when a split has too little to fit a judge on.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from facts.toolkit.errors import FactsError

from .judges import FAMILIES, StatisticalJudge, reference_features

PERFORMER_AXES = ("actor", "performer", "speaker", "person")


def take_label(window_labels: np.ndarray) -> int | None:
    """The most frequent label of a take's windows (ties: the smallest), None for no window."""
    w = np.asarray(window_labels, np.int64)
    return int(np.bincount(w).argmax()) if w.size else None


class SplitJudges:
    """Statistical judges of every style axis, fitted on one split of a dataset store."""

    def __init__(self, store: Any, split: str = "train", reference_style: Mapping[int, int] | None = None) -> None:
        self.axes = [(n, tuple(labels)) for n, labels in store.style_axes]
        self.fps = float(store.fps)
        names = [n for n, _ in self.axes]
        self.performer = next((names.index(p) for p in PERFORMER_AXES if p in names), None)
        rows = store.takes.in_split(split)
        if len(rows) == 0:
            raise FactsError(f"{store.path}: the {split} split has no takes to fit the judges on")
        table = store.takes
        takes = [(np.asarray(table.styles[r], np.int64),
                  np.asarray(store.frames[int(table.offset[r]) : int(table.offset[r] + table.length[r])], np.float64))
                 for r in rows]
        self._own: dict[tuple[int, str], np.ndarray] = {}
        self._new: dict[str, np.ndarray] | None = None
        self.reference_style = dict(reference_style) if reference_style is not None else None
        relative = self.performer is not None or self.reference_style is not None
        if relative:
            groups = ({int(s[self.performer]) for s, _ in takes} if self.performer is not None else {0})
            for p in sorted(groups):
                mine = [(s, x) for s, x in takes if self.performer is None or int(s[self.performer]) == p]
                if self.reference_style is not None:
                    mine = [(s, x) for s, x in mine if all(int(s[a]) == v for a, v in self.reference_style.items())]
                    if not mine:
                        continue  # this performer has no take in the reference style: their takes are left out
                for family in FAMILIES:
                    self._own[(p, family)] = reference_features([x for _, x in mine], self.fps, family)
            takes = [(s, x) for s, x in takes if (self._key(s), FAMILIES[0]) in self._own]
            if not takes:
                raise FactsError(f"{store.path}: no training take is in the reference style")
        self.judges: dict[tuple[int, str], StatisticalJudge] = {}
        self.skipped: list[str] = []
        for a, (axis, labels) in enumerate(self.axes):
            if len({int(s[a]) for s, _ in takes}) < 2:
                self.skipped.append(f"{axis}: one label in the {split} split")
                continue
            for family in FAMILIES:
                refs = None
                if relative and a != self.performer:
                    refs = [self._own[(self._key(s), family)] for s, _ in takes]
                self.judges[(a, family)] = StatisticalJudge.fit([(int(s[a]), x) for s, x in takes], labels, self.fps,
                                                                family, refs)

    def _key(self, style: np.ndarray) -> int:
        return int(style[self.performer]) if self.performer is not None else 0

    def use_reference(self, frames: np.ndarray) -> None:
        """Read every take judged from now on relative to ``frames``, a take of its performer in the
        reference style (the judges must have been fitted with ``reference_style``)."""
        if self.reference_style is None:
            raise FactsError("these judges were fitted without a reference style: they cannot read a reference take")
        self._new = {family: reference_features([np.asarray(frames, np.float64)], self.fps, family)
                     for family in FAMILIES}

    def reference(self, style: np.ndarray, family: str) -> np.ndarray | None:
        """The performer reference of a take in ``style``: the reference take's (:meth:`use_reference`),
        else its training performer's (None: no performer axis, or one not in training)."""
        if self._new is not None:
            return self._new[family]
        if self.performer is None and self.reference_style is None:
            return None
        return self._own.get((self._key(style), family))

    def judge(self, x: np.ndarray, axis: int, style: np.ndarray) -> dict[str, int]:
        """``{family: label index}`` the judges of ``axis`` give take ``x``, whose performer is ``style``'s.

        A judge that reads relative to a performer is left out for a performer the training split
        never saw; so is a take shorter than a judge window.
        """
        out = {}
        for family in FAMILIES:
            judge = self.judges.get((axis, family))
            if judge is None:
                continue
            ref = self.reference(style, family) if judge.relative else None
            if judge.relative and ref is None:
                continue
            try:
                out[family] = judge.labels.index(judge.judge(x, ref))
            except FactsError:
                continue
        return out
