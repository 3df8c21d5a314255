"""Style labels: per-axis vocabularies, label checks, and the one-hot style code.

A dataset has style axes (``emotion``, ``actor``, ...), each with a sorted, stable tuple of
labels. A take's style is one label index per axis (int64 ``[A]``); the style code a network
sees is the per-axis one-hot vectors concatenated in axis order, ``C = sum(len(labels))``
wide (:func:`one_hot`, :func:`encode`, :func:`layout`).

:func:`build_axes` derives the vocabularies from a manifest and checks them: a label that
differs from another only by case, spaces, ``-`` or ``_`` (``Happy`` / ``happy``) is an error
naming the manifest line, as is a label outside a vocabulary given with ``--labels``, an axis
with a single label (nothing to transfer between) and a manifest with no style axis. A label
seen once while every other label on its axis is common is reported as a warning (a likely
typo, but also a legitimate rare style). Errors are :class:`FactsError` / :class:`FormatError`.

:func:`performer_column` names the manifest column that says who performs each take
(:data:`PERFORMER_COLUMNS`); a dataset keeps it per take where it is no style axis.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from facts.toolkit.errors import FactsError
from facts.toolkit.manifest import Manifest

StyleAxes = list[tuple[str, tuple[str, ...]]]
"""``[(axis_name, labels), ...]`` in code order; labels sorted."""

#: Manifest columns that name who performs a take, in order of preference.
PERFORMER_COLUMNS: tuple[str, ...] = ("actor", "performer", "speaker", "person")

# A singleton label is only suspicious when every other label on the axis is at least this common.
COMMON_COUNT = 5


def performer_column(columns: Sequence[str]) -> str | None:
    """The first of :data:`PERFORMER_COLUMNS` among ``columns`` (a manifest's or a dataset's axes), else None."""
    return next((c for c in PERFORMER_COLUMNS if c in columns), None)


@dataclass(frozen=True)
class AxesReport:
    """The vocabularies chosen for a manifest and the warnings found while checking them."""

    axes: StyleAxes
    warnings: tuple[str, ...]


def n_codes(axes: StyleAxes) -> int:
    """``C``: the width of the style code (sum of the axis sizes)."""
    return sum(len(labels) for _, labels in axes)


def layout(axes: StyleAxes) -> dict[str, slice]:
    """Axis name -> the slice of the style code holding its one-hot block."""
    out: dict[str, slice] = {}
    start = 0
    for name, labels in axes:
        out[name] = slice(start, start + len(labels))
        start += len(labels)
    return out


def describe_layout(axes: StyleAxes) -> list[str]:
    """Lines describing the code layout, e.g. ``emotion [0:3]: happy neutral sad`` (model cards)."""
    return [
        f"{name} [{s.start}:{s.stop}]: {' '.join(labels)}" for (name, labels), s in zip(axes, layout(axes).values())
    ]


def label_index(axes: StyleAxes, axis: str, label: str) -> int:
    """Index of ``label`` on ``axis``; :class:`FactsError` listing the known labels if unknown."""
    for name, labels in axes:
        if name == axis:
            if label not in labels:
                raise FactsError(f"unknown {axis} label {label!r}; known: {', '.join(labels)}")
            return labels.index(label)
    raise FactsError(f"unknown style axis {axis!r}; axes: {', '.join(n for n, _ in axes)}")


def encode_indices(values: Mapping[str, str], axes: StyleAxes) -> np.ndarray:
    """int64 ``[A]`` label indices for ``values`` (axis -> label); every axis must be given."""
    unknown = [a for a in values if a not in {n for n, _ in axes}]
    if unknown:
        raise FactsError(f"unknown style axis {unknown[0]!r}; axes: {', '.join(n for n, _ in axes)}")
    missing = [n for n, _ in axes if n not in values]
    if missing:
        raise FactsError(f"no label given for style axis {missing[0]!r} (axes: {', '.join(n for n, _ in axes)})")
    return np.array([label_index(axes, name, values[name]) for name, _ in axes], dtype=np.int64)


def encode(values: Mapping[str, str], axes: StyleAxes) -> np.ndarray:
    """float32 ``[C]`` style code for a style chosen by name, e.g. ``{"emotion": "happy"}``."""
    return one_hot(encode_indices(values, axes)[None, :], axes)[0]


def one_hot(styles: Any, axes: StyleAxes) -> Any:
    """Per-axis one-hot of label indices ``[B, A]``, concatenated: float32 ``[B, C]``.

    Accepts a torch tensor (returns a tensor on the same device, with no host round trip, so
    a training step does not wait on it) or a NumPy array (returns an array). Indices out of
    an axis's range raise :class:`FactsError` (on the GPU, a device-side assert).
    """
    sizes = [len(labels) for _, labels in axes]
    if styles.ndim != 2 or styles.shape[1] != len(sizes):
        raise FactsError(f"styles must be [batch, {len(sizes)}] label indices, got shape {tuple(styles.shape)}")
    if isinstance(styles, np.ndarray):
        return _one_hot_numpy(styles, sizes)
    import torch
    import torch.nn.functional as F

    styles = styles.long()
    try:
        return torch.cat([F.one_hot(styles[:, a], n) for a, n in enumerate(sizes)], dim=1).float()
    except RuntimeError as e:
        raise FactsError(f"style index out of range for axis sizes {sizes} ({e})") from None


def _one_hot_numpy(styles: np.ndarray, sizes: list[int]) -> np.ndarray:
    styles = styles.astype(np.int64)
    if ((styles < 0) | (styles >= np.array(sizes))).any():
        raise FactsError(f"style index out of range for axis sizes {sizes}")
    offsets = np.cumsum([0] + sizes[:-1])
    out = np.zeros((styles.shape[0], sum(sizes)), dtype=np.float32)
    np.put_along_axis(out, styles + offsets, 1.0, axis=1)
    return out


def _folded(label: str) -> str:
    """The label with case, spaces, '-' and '_' removed: variants that fold alike are typos."""
    return "".join(ch for ch in label.casefold() if ch not in " -_")


def _near_miss(a: str, b: str) -> bool:
    """One insertion, deletion or substitution apart (letters only: ``s01``/``s02`` are not typos)."""
    if abs(len(a) - len(b)) > 1 or a == b or min(len(a), len(b)) < 3:
        return False
    i = 0
    while i < min(len(a), len(b)) and a[i] == b[i]:
        i += 1
    if len(a) == len(b):
        rest_equal = a[i + 1 :] == b[i + 1 :]
        return rest_equal and not (a[i].isdigit() and b[i].isdigit())
    short, long_ = (a, b) if len(a) < len(b) else (b, a)
    return short[i:] == long_[i + 1 :] and not long_[i].isdigit()


def build_axes(
    manifest: Manifest,
    axes: Sequence[str] | None = None,
    labels: Mapping[str, Sequence[str]] | None = None,
) -> AxesReport:
    """Choose the style axes (default: every manifest style column) and their sorted labels.

    ``labels`` gives an axis its whole vocabulary (``--labels emotion=happy,neutral,sad``);
    labels it lists that no take uses are kept (and warned about) so codes stay stable across
    datasets. Raises :class:`FormatError` naming the line of a bad label.
    """
    labels = dict(labels or {})
    chosen = list(manifest.style_axes if axes is None else axes)
    if not chosen:
        raise FactsError(f"{manifest.path}: no style axis: add a style column (e.g. 'emotion') to the manifest")
    for name in list(chosen) + list(labels):
        if name not in manifest.style_axes:
            known = ", ".join(manifest.style_axes) or "none"
            raise FactsError(f"{manifest.path}: no style column {name!r} (style columns: {known})")
    if len(set(chosen)) != len(chosen):
        raise FactsError(f"style axis listed twice in {', '.join(chosen)}")
    warnings: list[str] = []
    out: StyleAxes = []
    for axis in chosen:
        counts = Counter(row.styles[axis] for row in manifest.rows)
        first_line = {}
        for row in manifest.rows:
            first_line.setdefault(row.styles[axis], row)
        if axis in labels:
            vocab = tuple(sorted(set(labels[axis])))
            for value, row in first_line.items():
                if value not in vocab:
                    raise manifest.error(row, f"{axis} label {value!r} is not in --labels ({', '.join(vocab)})", axis)
            unused = [v for v in vocab if v not in counts]
            if unused:
                warnings.append(f"{axis}: labels {', '.join(unused)} are given but no take uses them")
        else:
            vocab = tuple(sorted(counts))
            _check_typos(manifest, axis, counts, first_line, warnings)
        if len(vocab) < 2:
            others = [a for a in chosen if a != axis]
            hint = f"leave it out with --styles {','.join(others)}" if others else "add takes in another style"
            raise FactsError(
                f"{manifest.path}: style axis {axis!r} has the single label {vocab[0]!r} in all "
                f"{len(manifest.rows)} takes, so there is nothing to transfer between; {hint}"
            )
        out.append((axis, vocab))
    return AxesReport(out, tuple(warnings))


def _check_typos(manifest: Manifest, axis: str, counts: Counter, first_line: dict, warnings: list[str]) -> None:
    by_fold: dict[str, list[str]] = {}
    for value in counts:
        by_fold.setdefault(_folded(value), []).append(value)
    for variants in by_fold.values():
        if len(variants) > 1:
            # Report the rarer spelling's first line: that is the one most likely mistyped.
            variants.sort(key=lambda v: (counts[v], first_line[v].line))
            odd, usual = variants[0], variants[-1]
            raise manifest.error(
                first_line[odd],
                f"{axis} label {odd!r} differs from {usual!r} only in case or spacing; known labels: "
                f"{', '.join(sorted(counts))} (fix the spelling, or pass --labels {axis}=... to confirm)",
                axis,
            )
    for value, n in counts.items():
        others = [v for v in counts if v != value]
        if n == 1 and others and all(counts[v] >= COMMON_COUNT for v in others):
            near = [v for v in others if _near_miss(value, v)]
            hint = f" (a typo of {near[0]!r}?)" if near else ""
            row = first_line[value]
            warnings.append(
                f"{manifest.path}: line {row.line}: {axis} label {value!r} is used by one take only{hint}; "
                f"known labels: {', '.join(sorted(counts))}"
            )
