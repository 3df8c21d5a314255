"""The evaluation's style judges: the statistical ones fitted on a training split, and E at take level.

:class:`SplitJudges` fits, for every style axis of a dataset, one :class:`~facts.evaluation.judges.
StatisticalJudge` per feature family (``levels``, ``dynamics``) on the training split's takes only.
When the dataset has a performer axis (named ``actor``, ``performer``, ``speaker`` or ``person``),
the judges of the other axes read each take relative to its performer: the mean features of that
performer's training takes are taken off, so a judge tells the emotion and not who performs it.

:func:`take_label` turns E's per-window predictions into one label per take (the most frequent),
so that E and the statistical judges count the same thing: transfers judged the target style.

Raises :class:`~facts.toolkit.errors.FactsError` when a split has too little to fit a judge on.
"""

from __future__ import annotations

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

    def __init__(self, store: Any, split: str = "train") -> None:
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
        if self.performer is not None:
            for p in sorted({int(s[self.performer]) for s, _ in takes}):
                mine = [x for s, x in takes if int(s[self.performer]) == p]
                for family in FAMILIES:
                    self._own[(p, family)] = reference_features(mine, self.fps, family)
        self.judges: dict[tuple[int, str], StatisticalJudge] = {}
        self.skipped: list[str] = []
        for a, (axis, labels) in enumerate(self.axes):
            if len({int(s[a]) for s, _ in takes}) < 2:
                self.skipped.append(f"{axis}: one label in the {split} split")
                continue
            for family in FAMILIES:
                refs = None
                if self.performer is not None and a != self.performer:
                    refs = [self._own[(int(s[self.performer]), family)] for s, _ in takes]
                self.judges[(a, family)] = StatisticalJudge.fit([(int(s[a]), x) for s, x in takes], labels, self.fps,
                                                                family, refs)

    def reference(self, style: np.ndarray, family: str) -> np.ndarray | None:
        """The performer reference of a take in ``style`` (None: no performer axis, or one not in training)."""
        if self.performer is None:
            return None
        return self._own.get((int(style[self.performer]), family))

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
