"""The text a clip was read from, kept so that writing it back changes only what changed.

Text readers (Live Link Face, generic CSV) attach a :class:`SourceText` to the clip's extras
under :data:`SOURCE_KEY`: the file's text, its byte-order mark, which line holds
each frame, which field holds each control, and the values as read. :func:`rewrite` gives
the file's bytes back with only the cells of controls whose values changed re-encoded (by
:func:`facts.toolkit.number_text.encode_cells`): header spelling and order, timecodes, the
time column, untouched columns' formatting, lost rows, blank lines and line endings (LF or
CRLF, row by row) are the bytes that were read. It declines (returns ``None``) when the
clip no longer has the controls or frames it was read with, so the writer falls back to its
own layout.

Offers :class:`SourceText`, :data:`SOURCE_KEY`, :func:`source_of`, :func:`rewrite` and
:func:`write_text_clip` (the writers' shared last step); raises nothing of its own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .atomic import atomic_file
from .number_text import encode_cells

if TYPE_CHECKING:
    from .clip import Clip

SOURCE_KEY = "source_text"
_BOM = "\ufeff"


@dataclass(frozen=True, eq=False)
class SourceText:
    """A text clip file as read: ``format`` (``livelinkface``/``csv``), ``text`` (decoded),
    ``bom``, ``rows`` (int64 ``[F]``: the 0-based line of each frame), ``delimiter``,
    ``columns`` (the field of each control), ``names`` and ``values`` (float32 ``[F, N]``, lost
    rows as filled) as read, ``lost`` (bool ``[F]``)."""

    format: str
    text: str
    bom: bool
    rows: np.ndarray
    delimiter: str
    columns: tuple[int, ...]
    names: tuple[str, ...]
    values: np.ndarray
    lost: np.ndarray


def source_of(extras: dict[str, Any], format: str) -> SourceText | None:
    """The clip's :class:`SourceText` when it was read from a file of ``format``."""
    source = extras.get(SOURCE_KEY)
    return source if isinstance(source, SourceText) and source.format == format else None


def rewrite(source: SourceText, names: tuple[str, ...], values: np.ndarray) -> bytes | None:
    """The source file with the changed controls' cells re-encoded, or ``None`` when the clip
    (``names``, float32 ``values``) no longer lines up with what was read."""
    if names != source.names or values.shape != source.values.shape:
        return None
    changed = [j for j in range(len(names))
               if not np.array_equal(values[:, j].view(np.uint32), source.values[:, j].view(np.uint32))]
    prefix = _BOM if source.bom else ""
    if not changed:
        return (prefix + source.text).encode("utf-8")
    lines = source.text.split("\n")  # each line keeps any "\r": joining gives the text back
    live = np.flatnonzero(~source.lost)
    text_rows = [lines[source.rows[r]] for r in live]
    if any('"' in t for t in text_rows):
        return None  # quoted cells: splitting on the delimiter would not find the fields
    cells = encode_cells(np.ascontiguousarray(values[np.ix_(live, changed)]))
    fields = [source.columns[j] for j in changed]
    d = source.delimiter
    for r, text, new in zip(live.tolist(), text_rows, cells):
        cr = text.endswith("\r")
        parts = (text[:-1] if cr else text).split(d)
        for f, cell in zip(fields, new):
            parts[f] = cell
        lines[source.rows[r]] = d.join(parts) + ("\r" if cr else "")
    return (prefix + "\n".join(lines)).encode("utf-8")


def write_text_clip(clip: Clip, path: Path, format: str, layout_bytes: Callable[[Clip, Path], bytes]) -> Path:
    """Write ``clip`` to ``path`` atomically: the file it was read from (a ``format`` file)
    with only the changed cells re-encoded when it still lines up, else ``layout_bytes``."""
    source = source_of(clip.extras, format)
    data = rewrite(source, clip.names, clip.values) if source is not None else None
    if data is None:
        data = layout_bytes(clip, path)
    with atomic_file(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
    return path
