"""Blendshape arrays without names: ``.npy`` files and headerless CSV (format ``array``).

A ``.npy`` holds ``[frames, columns]`` numbers; a headerless CSV (its first row is numbers,
comma, semicolon or tab delimited) holds the same as text. Neither says which column is
which control, nor the frame rate, so reading needs ``names`` (an order of
:mod:`facts.toolkit.name_orders` such as ``arkit`` or ``mediapipe``, or a names file) and
``fps``; without ``names`` the error says which known orders the column count fits (nothing
is guessed). MediaPipe's ``_neutral`` column is dropped. A ``.npy`` of strings is a names file
(:func:`~facts.toolkit.name_orders.names_in_npy`), not weights: reading it as a clip says so
and gives its real shape.

Writing gives a bare array back: ``.npy`` (float32), or headerless CSV for ``.csv``/``.tsv``/
``.txt`` (values as :func:`facts.toolkit.number_text.encode_rows`).

Offers :func:`read`, :func:`write`, :func:`sniff_headerless`, :func:`column_count`,
:func:`is_npy`. Raises
:class:`~facts.toolkit.errors.FormatError` naming the file (line and column for text).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .atomic import atomic_file
from .clip import Clip
from .errors import FormatError
from .format_csv import (
    check_line_ends,
    data_lines,
    parse_numeric_rows,
    read_text,
    sniff_delimiter,
    split_header,
)
from .input_files import read_head
from .name_orders import DROPPED, orders_hint, resolve_names
from .number_text import encode_rows
from .versioned_npz import load_npy

NAME = "array"
NPY_MAGIC = b"\x93NUMPY"


def sniff_headerless(first_line: str) -> bool:
    """Whether a text file's first non-blank line is all numbers (no header of names)."""
    try:
        fields = split_header(first_line, sniff_delimiter(first_line))
        [float(f) for f in fields]
    except (ValueError, FormatError):  # FormatError: a line the csv module refuses; the reader says where
        return False
    return bool(fields)


def is_npy(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` starts like a ``.npy`` array (a regular file only: see :mod:`.input_files`)."""
    return read_head(path, len(NPY_MAGIC)) == NPY_MAGIC


def _load(path: Path) -> np.ndarray:
    if is_npy(path):
        arr = load_npy(path)
        if arr.dtype.kind in "US":
            raise FormatError(path, f"a .npy of {arr.size} strings (shape {arr.shape}): a names file, not "
                              f"blendshape weights; give it as --names {path.name} when reading the weights")
        if arr.ndim not in (1, 2) or not np.issubdtype(arr.dtype, np.number):
            raise FormatError(path, f"a .npy of blendshape weights must be numbers [frames, columns], got "
                              f"{arr.dtype} {arr.shape}")
        return (arr[:, None] if arr.ndim == 1 else arr).astype(np.float64)
    text = read_text(path)
    check_line_ends(path, text)
    first, first_line, rest, numbers = data_lines(text)
    if not first:
        raise FormatError(path, "empty file (zero frames)")
    delim = sniff_delimiter(first)
    width = len(split_header(first, delim, path, first_line))
    columns = list(range(1, width + 1))  # errors name columns by number: there are no names
    return parse_numeric_rows(path, [first] + rest, [first_line] + numbers, delim, columns)


def column_count(path: str | os.PathLike[str]) -> int:
    """How many columns the array holds."""
    return int(_load(Path(path)).shape[1])


def read(path: str | os.PathLike[str], fps: float | None = None, names: str | None = None) -> Clip:
    """Read a bare array; ``names`` (an order or a names file) and ``fps`` are required."""
    path = Path(path)
    table = _load(path)
    if names is None:
        raise FormatError(path, "a bare array without control names: " + orders_hint(table.shape[1]))
    columns = resolve_names(names, table.shape[1], path)
    if fps is None:
        raise FormatError(path, "a bare array has no frame rate: pass it (--fps, --in-fps)")
    keep = [i for i, n in enumerate(columns) if n not in DROPPED]
    return Clip(table[:, keep], tuple(columns[i] for i in keep), float(fps), None, path, {})


def write(clip: Clip, path: str | os.PathLike[str]) -> Path:
    """Write the clip's values as a bare ``.npy`` (float32), or headerless CSV for text suffixes."""
    path = Path(path)
    with atomic_file(path) as tmp:
        if path.suffix.lower() in (".csv", ".tsv", ".txt"):
            sep = "\t" if path.suffix.lower() == ".tsv" else ","
            Path(tmp).write_bytes(encode_rows(clip.values, sep=sep))
        else:
            with open(tmp, "wb") as f:
                np.save(f, clip.values)
    return path
