"""Reading and writing clips in any supported format, chosen by content, extension or name.

Formats (:data:`FORMATS`): ``livelinkface`` (Epic Live Link Face CSV), ``csv`` (generic
CSV; MediaPipe blendshape CSVs read as ARKit), ``a2f`` (NVIDIA Audio2Face blendshape JSON),
``npz`` (the toolkit's own ``facts.clip`` file) and ``array`` (a ``.npy`` or headerless CSV
without names, read only with ``names=``, :mod:`facts.toolkit.format_array`).
:func:`detect_format` reads a file's first bytes: a zip archive is an
``.npz`` (``aligned`` when it declares the aligned-take schema, which is not a clip), a JSON
object is Audio2Face, a header starting ``Timecode,BlendShapeCount`` is Live Link Face, a
``.npy`` or a first row of numbers is a bare array, any other text is CSV; an ``.npz`` or
``.json`` name on other content is an error. For writing, the extension decides: ``.npz``,
``.json``, and for ``.csv`` (``.tsv``, ``.txt``) Live Link Face when the clip is a complete
ARKit-52 set (rotations allowed), generic CSV otherwise.
``format=`` always overrides.

Format details that writers need for exact rewriting travel in ``Clip.extras``:
``llf_timecodes``/``llf_timecode_base`` (Live Link Face rows, also kept by ``.npz``),
``csv_time_offset`` (the first ``time`` of a CSV), ``a2f`` (Audio2Face's other keys) and
``source_text`` (the text read, :mod:`facts.toolkit.source_text`). Live Link Face and CSV
files may hold lost rows (tracking loss): ``read_clip(lost=...)`` picks how they are filled
(:mod:`facts.toolkit.lost`).

Offers :func:`read_clip`, :func:`write_clip`, :func:`detect_format`,
:func:`format_for_writing`, :func:`canonical_format`, :class:`ClipFormat`, :data:`FORMATS`.
Raises :class:`~facts.toolkit.errors.FormatError` for unreadable files and
:class:`~facts.toolkit.errors.FactsError` for an unknown format name.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from . import format_a2f, format_array, format_csv, format_livelinkface, format_npz
from .clip import Clip
from .errors import FactsError, FormatError
from .input_files import read_head
from .lost import DEFAULT_POLICY, check_policy
from .rigs import get_rig
from .versioned_npz import schema_of

ALIGNED = "aligned"


@dataclass(frozen=True)
class ClipFormat:
    """A clip file format: its name, what it is, its extensions, reader and writer."""

    name: str
    description: str
    extensions: tuple[str, ...]
    read: Callable[..., Clip]
    write: Callable[[Clip, Path], Path]


FORMATS: dict[str, ClipFormat] = {
    f.name: f
    for f in (
        ClipFormat(format_livelinkface.NAME, "Epic Live Link Face CSV", (".csv",), format_livelinkface.read,
                   format_livelinkface.write),
        ClipFormat(format_csv.NAME, "generic CSV (control names header, optional time/frame column)",
                   (".csv", ".tsv", ".txt"), format_csv.read, format_csv.write),
        ClipFormat(format_a2f.NAME, "NVIDIA Audio2Face blendshape JSON", (".json",), format_a2f.read, format_a2f.write),
        ClipFormat(format_npz.NAME, "facts clip .npz (schema facts.clip)", (".npz",), format_npz.read,
                   format_npz.write),
        ClipFormat(format_array.NAME, "bare array without names (.npy or headerless CSV; needs --names)",
                   (".npy",), format_array.read, format_array.write),
    )
}
# Formats whose files can hold lost rows (tracking loss), read with a fill policy.
_WITH_LOST_ROWS = (format_livelinkface.NAME, format_csv.NAME)
_ALIASES = {"llf": "livelinkface", "live-link-face": "livelinkface", "audio2face": "a2f", "json": "a2f",
            "tsv": "csv"}


def canonical_format(name: str) -> str:
    """A format's name in :data:`FORMATS` from it or an alias (``llf``, ``json``, ``tsv`` ...)."""
    key = _ALIASES.get(name.strip().lower(), name.strip().lower())
    if key not in FORMATS:
        raise FactsError(f"unknown format {name!r} (known: {', '.join(FORMATS)})")
    return key


def detect_format(path: str | os.PathLike[str]) -> str:
    """The format of an existing file, from its content (``aligned`` for aligned takes)."""
    path = Path(path)
    head = read_head(path, 65536)
    if head.startswith(b"PK"):
        return ALIGNED if schema_of(path) == "facts.aligned" else "npz"
    if head.startswith(format_array.NPY_MAGIC):
        return format_array.NAME
    suffix = path.suffix.lower()
    if suffix == ".npz":
        raise FormatError(path, "not an .npz (zip) file, whatever its name says")
    if b"\x00" in head:
        raise FormatError(path, "a binary file, not a clip format facts reads (livelinkface, csv, a2f, npz; "
                          "text must be UTF-8)")
    text = head.decode("utf-8-sig", errors="replace")
    if not text.strip():
        raise FormatError(path, "empty file (zero frames)")
    if suffix == ".json" and not text.lstrip().startswith(("{", "[")):
        raise FormatError(path, "not JSON, whatever its name says", line=1)
    if format_a2f.sniff(text):
        return "a2f"
    first = next(line for line in text.splitlines() if line.strip())
    if format_livelinkface.sniff(first):
        return "livelinkface"
    if format_array.sniff_headerless(first):
        return format_array.NAME
    if text.lstrip().startswith(("{", "[")):
        return "a2f"  # JSON, but not one we recognise: the a2f reader says what is missing
    return "csv"


def read_clip(path: str | os.PathLike[str], format: str | None = None, fps: float | None = None,
              lost: str = DEFAULT_POLICY, names: str | None = None) -> Clip:
    """Read a clip; ``format`` overrides detection, ``fps`` the rate the file gives, ``lost``
    (``interpolate``, ``hold``, ``error``) fills frames where tracking was lost, ``names``
    (an order such as ``arkit`` or ``mediapipe``, or a names file) names a bare array's columns."""
    check_policy(lost)
    name = canonical_format(format) if format else detect_format(path)
    if name == ALIGNED:
        raise FormatError(path, "a facts aligned take (phoneme/viseme probabilities), not an animation clip; "
                          "'facts info' describes it")
    if name == format_array.NAME:
        return format_array.read(path, fps=fps, names=names)
    if names is not None:
        raise FactsError(f"{path}: --names is for arrays without names (.npy, headerless CSV); this file is "
                         f"{name} and names its columns")
    if name in _WITH_LOST_ROWS:
        return FORMATS[name].read(path, fps=fps, lost=lost)
    return FORMATS[name].read(path, fps=fps)


def format_for_writing(clip: Clip, path: str | os.PathLike[str]) -> str:
    """The format :func:`write_clip` picks for ``path`` by its extension (see the module doc)."""
    suffix = Path(path).suffix.lower()
    candidates = [f.name for f in FORMATS.values() if suffix in f.extensions]
    if not candidates:
        raise FactsError(f"{path}: cannot tell the format from the extension {suffix or '(none)'!r}; "
                         f"name one ({', '.join(FORMATS)})")
    if format_livelinkface.NAME in candidates and not get_rig("arkit").match(clip.names).complete:
        candidates.remove(format_livelinkface.NAME)
    return candidates[0]


def write_clip(clip: Clip, path: str | os.PathLike[str], format: str | None = None) -> Path:
    """Write ``clip`` to ``path`` atomically, in ``format`` or the one its extension implies."""
    name = canonical_format(format) if format else format_for_writing(clip, path)
    return FORMATS[name].write(clip, Path(path))
