"""Per-style statistics of a dataset's training takes, and the file that keeps them.

:class:`StyleStatistics` holds, for every combination of style labels in the training split (an
emotion, or an actor and an emotion), each control's mean, standard deviation and mean power
spectrum, and every control's training range. These are what the statistical transfer methods
(:mod:`facts.statistics.methods`) map between, and what the evaluation's baselines are made of.

- :meth:`StyleStatistics.fit` from ``(labels, frames)`` pairs, :meth:`StyleStatistics.from_store`
  from a dataset store's training split;
- :meth:`StyleStatistics.moments` for a partial style (``{axis: label}``): the combination's
  moments, or those pooled over every combination that has the given labels;
- :func:`write_statistics` / :func:`read_statistics`: the JSON file (schema
  ``facts.style-statistics`` version 1), which also carries the face's lip-gap model when one was
  given, so a transfer can keep closures without the mesh.

Raises :class:`~facts.toolkit.errors.FactsError` for an empty training split or an unknown style,
:class:`~facts.toolkit.errors.SchemaVersionError` for a file of another version, and
:class:`~facts.toolkit.errors.FormatError` for a damaged one.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FactsError, FormatError, SchemaVersionError
from facts.toolkit.json_input import ANY, List, Nullable, Num, Obj, Str, check, read_json
from facts.toolkit.rigs import RIG_NAMES, get_rig

from .closure import LipGapModel
from .spectra import SpectrumSums, segment_length

SCHEMA = "facts.style-statistics"
VERSION = 1

StyleAxes = list[tuple[str, tuple[str, ...]]]


@dataclass(frozen=True)
class StyleMoments:
    """Per-control mean and standard deviation ``[N]``, mean power spectrum ``[F, N]``, and how
    many frames and spectrum segments they come from."""

    mean: np.ndarray
    sd: np.ndarray
    spectrum: np.ndarray
    frames: int
    segments: int


def pool(parts: Sequence[StyleMoments]) -> StyleMoments:
    """The moments of all the frames of ``parts`` together."""
    n = np.array([p.frames for p in parts], np.float64)
    if not len(parts) or n.sum() <= 0:
        raise ValueError("nothing to pool")
    w = n / n.sum()
    mean = sum(wi * p.mean for wi, p in zip(w, parts))
    second = sum(wi * (p.sd**2 + p.mean**2) for wi, p in zip(w, parts))
    seg = np.array([p.segments for p in parts], np.float64)
    spectrum = sum(si * p.spectrum for si, p in zip(seg, parts)) / max(seg.sum(), 1.0)
    return StyleMoments(mean, np.sqrt(np.maximum(second - mean**2, 0.0)), spectrum, int(n.sum()), int(seg.sum()))


class _Acc:
    def __init__(self, n: int, nfft: int) -> None:
        self.s = np.zeros(n)
        self.s2 = np.zeros(n)
        self.n = 0
        self.spectra = SpectrumSums(n, nfft)

    def add(self, x: np.ndarray) -> None:
        self.s += x.sum(0)
        self.s2 += (x * x).sum(0)
        self.n += len(x)
        self.spectra.add(x)

    def moments(self) -> StyleMoments:
        mean = self.s / self.n
        sd = np.sqrt(np.maximum(self.s2 / self.n - mean * mean, 0.0))
        return StyleMoments(mean, sd, self.spectra.mean(), self.n, self.spectra.segments)


class StyleStatistics:
    """Per-style moments and spectra of training takes (see the module doc)."""

    def __init__(
        self,
        controls: Sequence[str],
        rig: str,
        fps: float,
        axes: StyleAxes,
        low: np.ndarray,
        high: np.ndarray,
        styles: Mapping[tuple[int, ...], StyleMoments],
        nfft: int,
        lip_gap: LipGapModel | None = None,
        source: str = "",
        value_range: tuple[float, float] | None = None,
    ) -> None:
        self.controls = tuple(controls)
        self.rig = rig
        self.fps = float(fps)
        self.axes: StyleAxes = [(str(a), tuple(labels)) for a, labels in axes]
        self.low = np.asarray(low, np.float64)
        self.high = np.asarray(high, np.float64)
        self.styles = dict(styles)
        self.nfft = int(nfft)
        self.lip_gap = lip_gap
        self.source = source
        self.value_range = value_range
        if not self.styles:
            raise FactsError(f"{source or 'statistics'}: no training frames to estimate the styles from")

    @classmethod
    def fit(
        cls,
        takes: Iterable[tuple[Sequence[int], np.ndarray]],
        controls: Sequence[str],
        rig: str,
        fps: float,
        axes: StyleAxes,
        source: str = "",
    ) -> StyleStatistics:
        """Statistics of ``takes``: ``(style label indices [A], frames [T, N] raw)`` of each take."""
        nfft = segment_length(fps)
        acc: dict[tuple[int, ...], _Acc] = {}
        lo = hi = None
        for labels, frames in takes:
            x = np.asarray(frames, np.float64)
            if not len(x):
                continue
            acc.setdefault(tuple(int(v) for v in labels), _Acc(x.shape[1], nfft)).add(x)
            lo = x.min(0) if lo is None else np.minimum(lo, x.min(0))
            hi = x.max(0) if hi is None else np.maximum(hi, x.max(0))
        if lo is None or hi is None:
            raise FactsError(f"{source or 'statistics'}: no training frames to estimate the styles from")
        return cls(controls, rig, fps, axes, lo, hi, {k: a.moments() for k, a in acc.items()}, nfft, None, source,
                   _value_range(rig))

    @classmethod
    def from_store(cls, store: Any, split: str = "train") -> StyleStatistics:
        """The statistics of a dataset store's ``split`` (raw control units)."""
        takes = store.takes
        rows = takes.in_split(split)
        if len(rows) == 0:
            raise FactsError(f"{store.path}: the {split} split has no takes to estimate the styles from")
        spans = ((r, int(takes.offset[r]), int(takes.length[r])) for r in rows)
        return cls.fit(((takes.styles[r], store.frames[lo : lo + n]) for r, lo, n in spans), store.control_names,
                       store.rig, store.fps, store.style_axes, f"{store.path} ({split} split)")

    def with_lip_gap(self, lip_gap: LipGapModel | None) -> StyleStatistics:
        """The same statistics carrying ``lip_gap`` (for closure-safe transfers)."""
        if lip_gap is not None and tuple(lip_gap.names) != self.controls:
            raise FactsError(f"{lip_gap.source}: a lip-gap model for other controls than the statistics'")
        return StyleStatistics(self.controls, self.rig, self.fps, self.axes, self.low, self.high, self.styles,
                               self.nfft, lip_gap, self.source, self.value_range)

    def label_index(self, axis: str, label: str) -> tuple[int, int]:
        """``(axis index, label index)`` of ``axis=label``; a one-line error naming what exists."""
        names = [a for a, _ in self.axes]
        if axis not in names:
            raise FactsError(f"{self.source}: no style axis {axis!r}; axes: {', '.join(names)}")
        a = names.index(axis)
        labels = self.axes[a][1]
        if label not in labels:
            raise FactsError(f"{self.source}: style axis {axis!r} has no label {label!r}; labels: {', '.join(labels)}")
        return a, labels.index(label)

    def indices(self, style: Mapping[str, str]) -> dict[int, int]:
        """``{axis index: label index}`` of a partial style ``{axis: label}``."""
        return dict(self.label_index(a, label) for a, label in style.items())

    def seen(self, style: Mapping[int, int]) -> bool:
        """Whether some training take has the labels of ``style`` (``{axis index: label index}``)."""
        return any(all(k[a] == v for a, v in style.items()) for k in self.styles)

    def moments(self, style: Mapping[int, int]) -> StyleMoments:
        """Moments of the frames whose labels include ``style`` (``{axis index: label index}``)."""
        parts = [m for k, m in self.styles.items() if all(k[a] == v for a, v in style.items())]
        if not parts:
            shown = ", ".join(f"{self.axes[a][0]}={self.axes[a][1][v]}" for a, v in style.items())
            raise FactsError(f"{self.source}: no training take has the style {shown}")
        return parts[0] if len(parts) == 1 else pool(parts)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (:meth:`from_json` reverses it)."""
        return {
            "schema": SCHEMA,
            "version": VERSION,
            "source": self.source,
            "controls": list(self.controls),
            "rig": self.rig,
            "fps": self.fps,
            "nfft": self.nfft,
            "axes": [{"name": a, "labels": list(labels)} for a, labels in self.axes],
            "low": _floats(self.low),
            "high": _floats(self.high),
            "styles": [
                {"labels": list(k), "frames": m.frames, "segments": m.segments, "mean": _floats(m.mean),
                 "sd": _floats(m.sd), "spectrum": [_floats(row) for row in m.spectrum]}
                for k, m in sorted(self.styles.items())
            ],
            "lip_gap": None if self.lip_gap is None else self.lip_gap.to_json(),
            "value_range": None if self.value_range is None else list(self.value_range),
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any], where: str) -> StyleStatistics:
        """Rebuild from :meth:`to_json` output; :class:`FormatError` naming ``where`` for one that does not fit."""
        n = len(d["controls"])
        nfft = int(d["nfft"])
        bins = nfft // 2 + 1
        axes = [(a["name"], tuple(a["labels"])) for a in d["axes"]]
        styles = {}
        for i, s in enumerate(d["styles"]):
            labels = tuple(int(v) for v in s["labels"])
            if len(labels) != len(axes) or any(not 0 <= v < len(axes[a][1]) for a, v in enumerate(labels)):
                raise FormatError(where, f"styles[{i}]: labels {list(labels)} do not fit the axes")
            arrays = [np.asarray(s[k], np.float64) for k in ("mean", "sd", "spectrum")]
            if arrays[0].shape != (n,) or arrays[1].shape != (n,) or arrays[2].shape != (bins, n):
                raise FormatError(where, f"styles[{i}]: arrays of the wrong size for {n} controls and nfft {nfft}")
            styles[labels] = StyleMoments(*arrays, int(s["frames"]), int(s["segments"]))
        low, high = np.asarray(d["low"], np.float64), np.asarray(d["high"], np.float64)
        if low.shape != (n,) or high.shape != (n,):
            raise FormatError(where, f"low and high must hold {n} values")
        gap = d.get("lip_gap")
        lip = None if gap is None else LipGapModel.from_json(gap, where)
        vr = d.get("value_range")
        return cls(d["controls"], d["rig"], d["fps"], axes, low, high, styles, nfft, lip, str(d.get("source", "")),
                   None if vr is None else (float(vr[0]), float(vr[1])))


def _value_range(rig: str) -> tuple[float, float] | None:
    """A built-in rig's range of control values (ARKit: 0..1), or None for a custom rig."""
    if rig not in RIG_NAMES:
        return None
    lo, hi = get_rig(rig).value_range
    return float(lo), float(hi)


def _floats(a: np.ndarray) -> list[float]:
    # Seven significant digits: the file stays small and every value survives float32.
    return [float(f"{v:.7g}") for v in np.asarray(a, np.float64).ravel()]


_SPEC = Obj(
    {
        "schema": Str(choices=(SCHEMA,)),
        "version": Num(1, whole=True),
        "controls": List(Str(), min_len=1, max_len=100_000, unique=True),
        "rig": Str(),
        "fps": Num(0, 1000, above=True),
        "nfft": Num(16, 1 << 16, whole=True),
        "axes": List(Obj({"name": Str(), "labels": List(Str(), min_len=1, unique=True)}), min_len=1),
        "low": List(Num()),
        "high": List(Num()),
        "styles": List(Obj({"labels": List(Num(0, whole=True)), "frames": Num(1, whole=True),
                            "segments": Num(0, whole=True), "mean": List(Num()), "sd": List(Num(0)),
                            "spectrum": List(List(Num(0)))}), min_len=1),
    },
    {"lip_gap": ANY, "source": Str(empty=True), "value_range": Nullable(List(Num(), min_len=2, max_len=2))},
)


def write_statistics(stats: StyleStatistics, path: str | os.PathLike[str]) -> Path:
    """Write ``stats`` to ``path`` (JSON, schema ``facts.style-statistics`` v1), atomically."""
    path = Path(path)
    with atomic_file(path) as tmp:
        Path(tmp).write_text(json.dumps(stats.to_json()) + "\n", encoding="utf-8")
    return path


def read_statistics(path: str | os.PathLike[str]) -> StyleStatistics:
    """Read a statistics file; unknown versions are :class:`SchemaVersionError`, damage :class:`FormatError`."""
    head = read_json(path, "statistics file")
    if not isinstance(head, dict) or head.get("schema") != SCHEMA:
        raise FormatError(path, f"not a facts statistics file (schema {SCHEMA}); write one with facts fit-statistics")
    if head.get("version") != VERSION:
        raise SchemaVersionError(path, SCHEMA, head.get("version"), (VERSION,))
    check(head, _SPEC, path, "statistics file")
    return StyleStatistics.from_json(head, str(path))
