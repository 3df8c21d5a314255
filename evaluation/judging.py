"""The evaluation's style judges: the statistical ones fitted on a training split, and E at take level.

:class:`SplitJudges` fits, for every style axis of a dataset, one :class:`~facts.evaluation.judges.
StatisticalJudge` per feature family (``levels``, ``dynamics``, ``spectrum``) on the training split's takes only.
When the dataset tells its performers apart (an axis named ``actor``, ``performer``, ``speaker`` or
``person``, or such a manifest column kept with each take, naming several performers), the judges
of the other axes read each take relative to its performer: the mean features of that
performer's training takes are taken off, so a judge tells the emotion and not who performs it
(a performer the training split never saw, or one not named, is read relative to the training
performers' average). With a ``reference_style`` (e.g. emotion=neutral) the reference of a
training take is its performer's takes in that style (every training take's, when the dataset
does not tell performers apart), and :meth:`SplitJudges.use_reference` gives the judged takes one
reference of their own: a take of their performer in that style, for a performer the training
never saw.

:func:`take_label` turns E's per-window predictions into one label per take (the most frequent),
so that E and the statistical judges count the same thing: transfers judged the target style.

Raises :class:`~facts.toolkit.errors.FactsError` when a split has too little to fit a judge on.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from facts.datasets.styles import performer_column
from facts.toolkit.errors import FactsError

from .judges import FAMILIES, StatisticalJudge, reference_features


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
        column = performer_column(names)
        self._axis = None if column is None else names.index(column)
        rows = store.takes.in_split(split)
        if len(rows) == 0:
            raise FactsError(f"{store.path}: the {split} split has no takes to fit the judges on")
        table = store.takes
        # A performer column that is no style axis counts when it tells several performers apart.
        self._by_column = self._axis is None and len({table.performer_of(int(r)) for r in rows} - {None}) > 1
        takes = [(np.asarray(table.styles[r], np.int64),
                  np.asarray(store.frames[int(table.offset[r]) : int(table.offset[r] + table.length[r])], np.float64),
                  self._who(table.styles[r], table.performer_of(int(r))))
                 for r in rows]
        self._own: dict[tuple[str | None, str], np.ndarray] = {}
        self._average: dict[str, np.ndarray] = {}
        self._new: dict[str, np.ndarray] | None = None
        self.reference_style = dict(reference_style) if reference_style is not None else None
        self.relative = self._axis is not None or self._by_column or self.reference_style is not None
        if self.relative:
            for who in sorted({w for _, _, w in takes}, key=str):
                mine = [(s, x) for s, x, w in takes if w == who]
                if self.reference_style is not None:
                    mine = [(s, x) for s, x in mine if all(int(s[a]) == v for a, v in self.reference_style.items())]
                    if not mine:
                        continue  # this performer has no take in the reference style: their takes are left out
                for family in FAMILIES:
                    self._own[(who, family)] = reference_features([x for _, x in mine], self.fps, family)
            takes = [t for t in takes if (t[2], FAMILIES[0]) in self._own]
            if not takes:
                raise FactsError(f"{store.path}: no training take is in the reference style")
            for family in FAMILIES:
                self._average[family] = np.mean([v for (_, f), v in self._own.items() if f == family], axis=0)
        self.judges: dict[tuple[int, str], StatisticalJudge] = {}
        self.skipped: list[str] = []
        for a, (axis, labels) in enumerate(self.axes):
            if len({int(s[a]) for s, _, _ in takes}) < 2:
                self.skipped.append(f"{axis}: one label in the {split} split")
                continue
            for family in FAMILIES:
                refs = None
                if self.relative and a != self._axis:
                    refs = [self._own[(w, family)] for _, _, w in takes]
                self.judges[(a, family)] = StatisticalJudge.fit([(int(s[a]), x) for s, x, _ in takes], labels,
                                                                self.fps, family, refs)

    @property
    def performers(self) -> bool:
        """Whether the judges read each take relative to its own performer (an axis, or a column of several)."""
        return self._axis is not None or self._by_column

    def _who(self, style: np.ndarray, performer: str | None) -> str | None:
        """The performer of a take in ``style`` whose performer column says ``performer``; None: not told apart."""
        if self._axis is not None:
            return self.axes[self._axis][1][int(style[self._axis])]
        return performer if self._by_column else None

    def use_reference(self, frames: np.ndarray) -> None:
        """Read every take judged from now on relative to ``frames``, a take of its performer in the
        reference style (the judges must have been fitted with ``reference_style``)."""
        if self.reference_style is None:
            raise FactsError("these judges were fitted without a reference style: they cannot read a reference take")
        self._new = {family: reference_features([np.asarray(frames, np.float64)], self.fps, family)
                     for family in FAMILIES}

    def reference(self, style: np.ndarray, family: str, performer: str | None = None) -> np.ndarray | None:
        """The performer reference of a take in ``style`` performed by ``performer`` (the dataset's performer
        column): the reference take's (:meth:`use_reference`), else its training performer's, else (a
        performer the training split never saw, or not known) the training performers' average; None
        when the judges read takes as they are."""
        if self._new is not None:
            return self._new[family]
        if not self.relative:
            return None
        own = self._own.get((self._who(style, performer), family))
        return own if own is not None else self._average[family]

    def judge(self, x: np.ndarray, axis: int, style: np.ndarray, performer: str | None = None) -> dict[str, int]:
        """``{family: label index}`` the judges of ``axis`` give take ``x``, in ``style`` and performed by
        ``performer`` (see :meth:`reference`); a take shorter than a judge window is left out."""
        out = {}
        for family in FAMILIES:
            judge = self.judges.get((axis, family))
            if judge is None:
                continue
            ref = self.reference(style, family, performer) if judge.relative else None
            try:
                out[family] = judge.labels.index(judge.judge(x, ref))
            except FactsError:
                continue
        return out
