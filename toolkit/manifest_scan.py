"""A manifest from a folder of takes: style labels from the path, audio and TextGrids paired.

A pattern such as ``{actor}/{emotion}/{take}.csv`` says how a take's path (relative to the
folder, ``/``-separated) spells its labels: every ``{name}`` matches one path part or a
piece of one (no ``/``), literal text must match exactly, ``{_}`` matches anything and is
ignored. ``{take}`` is the take's own name; names that are manifest columns (``sentence``,
``split``, ``pair_group``, ``transcript``) fill those columns; every other name is a style
axis. The take id is ``{take}`` when the pattern has only that, else the placeholders' values
joined by ``-`` in pattern order (``A-happy-001``), so takes of the same name under different
actors stay apart.

Every file with an animation extension (``.csv``, ``.tsv``, ``.txt``, ``.json``, ``.npz``,
``.npy``; not ``*.aligned.npz`` or another facts file that is not a clip, not the manifest
being written) must match the pattern: one that does not is an error naming it, so a
misplaced take is never silently left out. A ``.npy`` of strings is a names file, not a take:
a bare array (``.npy``) takes the names file beside it (or in a folder above, the nearest),
or ``names`` (an order such as ``arkit``, or a file), and needs ``fps``; both go in the
manifest's ``names`` and ``fps`` columns. A take pairs with a WAV and a TextGrid in the same
folder named like it, or like what its name ends with after a ``_`` or ``-`` (FACEGOOD's
``bs_value_1114_2_01.npy`` and ``1114_2_01.wav``) when only one file fits (``audio`` and
``textgrid`` columns), and is then given an ``aligned`` path beside it (``NAME.aligned.npz``,
what ``facts align --manifest`` writes and ``facts build-dataset`` reads).

Every take is read once to hash its values (:class:`~facts.toolkit.hashing.SameContent`):
two takes with the same values are reported, naming both, and refused when their ``{split}``
differs.

Offers :func:`scan_folder` (returns a :class:`FolderScan`), :func:`write_folder_manifest` and
:func:`compile_pattern`.
Raises :class:`~facts.toolkit.errors.FactsError` for a bad pattern, an unmatched file,
duplicate take ids, a bare array without names or rate, copies of a take in two splits or a
folder with no takes.
"""

from __future__ import annotations

import os
import re
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .errors import FactsError
from .format_array import is_npy
from .formats import read_clip
from .hashing import SameContent, file_sha256, values_sha256
from .manifest import RESERVED, write_manifest
from .name_orders import ORDERS, names_in_npy
from .progress import Progress
from .versioned_npz import schema_of

ANIMATION_SUFFIXES = (".csv", ".tsv", ".txt", ".json", ".npz", ".npy")
#: facts ``.npz`` files that are not clips (an aligned take, a time warp).
NOT_CLIPS = ("facts.aligned", "facts.warp")
AUDIO_SUFFIXES = (".wav",)
TEXTGRID_SUFFIXES = (".textgrid",)
_FIELD = re.compile(r"\{([^{}]*)\}")
_COLUMN_FIELDS = ("sentence", "split", "pair_group", "transcript")


@dataclass(frozen=True)
class FolderScan:
    """What :func:`scan_folder` found: manifest rows (paths relative to the manifest's
    folder), the style axes, and each axis's labels with their take counts."""

    rows: tuple[dict[str, str], ...]
    axes: tuple[str, ...]
    labels: dict[str, Counter]
    names_files: tuple[Path, ...] = ()
    same_content: tuple[str, ...] = ()

    def summary_lines(self) -> list[str]:
        """Takes, pairings, names files and labels per axis, as ``facts manifest`` prints them."""
        audio = sum(1 for r in self.rows if "audio" in r)
        grids = sum(1 for r in self.rows if "textgrid" in r)
        lines = [f"{len(self.rows)} takes ({audio} with audio, {grids} with a TextGrid)"]
        if self.names_files:
            shown = ", ".join(p.name for p in self.names_files[:4]) + (" ..." if len(self.names_files) > 4 else "")
            lines.append(f"names files (not takes; the names of the arrays beside them): {shown}")
        for axis in self.axes:
            counts = self.labels[axis]
            lines.append(f"{axis}: {len(counts)} labels: " + ", ".join(f"{k} ({v})" for k, v in sorted(counts.items())))
        return lines


def compile_pattern(pattern: str) -> tuple[re.Pattern[str], tuple[str, ...]]:
    """The regular expression for ``pattern`` and its field names (``_`` left out)."""
    if not _FIELD.search(pattern):
        raise FactsError(f"--pattern {pattern!r} has no {{field}}; e.g. \"{{actor}}/{{emotion}}/{{take}}.csv\"")
    if pattern.startswith("/") or "\\" in pattern:
        raise FactsError(f"--pattern {pattern!r} must be a relative path with '/' separators")
    out, names, pos = [], [], 0
    for m in _FIELD.finditer(pattern):
        out.append(re.escape(pattern[pos:m.start()]))
        name = m.group(1).strip()
        if name == "_":
            out.append(r"[^/]+?")
        elif not name.isidentifier():
            raise FactsError(f"--pattern {pattern!r}: field {{{name}}} must be a name such as {{emotion}}")
        elif name in names:
            raise FactsError(f"--pattern {pattern!r}: field {{{name}}} appears twice")
        elif name in RESERVED and name not in ("take",) + _COLUMN_FIELDS:
            raise FactsError(f"--pattern {pattern!r}: {{{name}}} is a manifest path column, not a label")
        else:
            names.append(name)
            out.append(f"(?P<{name}>[^/]+?)")
        pos = m.end()
    out.append(re.escape(pattern[pos:]))
    return re.compile("".join(out) + r"\Z"), tuple(names)


def _candidates(folder: Path, skip: Path | None) -> tuple[list[Path], list[Path]]:
    """(take files, names files) below ``folder``."""
    files, names_files = [], []
    for dirpath, dirnames, filenames in os.walk(folder):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in sorted(filenames):
            p = Path(dirpath) / name
            lower = name.lower()
            if name.startswith(".") or lower.endswith(".aligned.npz") or not lower.endswith(ANIMATION_SUFFIXES):
                continue
            if skip is not None and p.resolve() == skip:
                continue
            if lower.endswith(".npz") and schema_of(p) in NOT_CLIPS:
                continue
            if lower.endswith(".npy") and is_npy(p) and names_in_npy(p) is not None:
                names_files.append(p)
                continue
            files.append(p)
    return files, names_files


def _partner(path: Path, suffixes: tuple[str, ...]) -> Path | None:
    """A file beside ``path`` with one of ``suffixes`` (any case) named like it, or like the end of
    its name after a ``_`` or ``-`` when only one such file is there."""
    siblings = [s for s in path.parent.iterdir() if s.suffix.lower() in suffixes and s.is_file()]
    exact = [s for s in siblings if s.stem == path.stem]
    if exact:
        return exact[0]
    ends = [s for s in siblings if s.stem and path.stem.endswith(("_" + s.stem, "-" + s.stem))]
    return ends[0] if len(ends) == 1 else None


def _array_names(path: Path, folder: Path, names_files: list[Path], names: str | None) -> Path | str:
    """The names of a bare array: ``names`` when given, else the nearest names file at or above it."""
    if names is not None:
        return names
    here = path.parent
    while True:
        found = [p for p in names_files if p.parent == here]
        if len(found) == 1:
            return found[0]
        if len(found) > 1:
            raise FactsError(f"{path}: a bare array, and {len(found)} names files beside it "
                             f"({', '.join(p.name for p in found)}); pass --names to say which")
        if here == folder or here == here.parent:
            raise FactsError(f"{path}: a bare array without column names: put its names .npy beside it, or pass "
                             f"--names (an order: {', '.join(ORDERS)}; or a names file)")
        here = here.parent


def _content_hash(path: Path, names: Path | str | None, fps: float | None) -> str:
    """The hash of a take's values, or of its bytes when it does not read on its own (a CSV that
    needs a rate, say: build-dataset will say so)."""
    try:
        clip = read_clip(path, names=None if names is None else str(names), fps=fps if names is not None else None)
    except FactsError:
        return "file:" + file_sha256(path)
    return values_sha256(clip.values)


def _row(path: Path, rel: str, regex: re.Pattern[str], fields: tuple[str, ...], axes: tuple[str, ...],
         out_dir: Path, names: Path | str | None, fps: float | None) -> dict[str, str]:
    """The manifest row of the take at ``path`` (``rel`` below the folder) that ``regex`` matched."""
    values = regex.match(rel).groupdict()
    take = values["take"] if fields == ("take",) else "-".join(values[n] for n in fields)
    row = {"take": take, "animation": os.path.relpath(path.resolve(), out_dir)}
    for column, suffixes in (("audio", AUDIO_SUFFIXES), ("textgrid", TEXTGRID_SUFFIXES)):
        partner = _partner(path, suffixes)
        if partner is not None:
            row[column] = os.path.relpath(partner.resolve(), out_dir)
    if "audio" in row or "textgrid" in row:
        row["aligned"] = os.path.relpath(path.resolve().with_name(path.stem + ".aligned.npz"), out_dir)
    row.update({n: values[n] for n in fields if n in _COLUMN_FIELDS})
    row.update({n: values[n] for n in axes})
    if names is not None:
        row["names"] = names if isinstance(names, str) and names.lower() in ORDERS else \
            os.path.relpath(Path(names).resolve(), out_dir)
        row["fps"] = repr(float(fps))
    return row


def scan_folder(folder: str | os.PathLike[str], pattern: str, manifest: str | os.PathLike[str],
                names: str | None = None, fps: float | None = None,
                on_warning: Callable[[str], None] | None = None) -> FolderScan:
    """Walk ``folder`` for takes matching ``pattern``; rows are relative to ``manifest``'s folder.
    ``names`` and ``fps`` are those of bare arrays; ``on_warning`` hears of takes with the same values."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FactsError(f"{folder}: no such folder")
    regex, fields = compile_pattern(pattern)
    out_dir = Path(manifest).resolve().parent
    axes = tuple(n for n in fields if n != "take" and n not in _COLUMN_FIELDS)
    rows: list[dict[str, str]] = []
    seen: dict[str, Path] = {}
    files, names_files = _candidates(folder, Path(manifest).resolve())
    same = SameContent()
    warnings: list[str] = []
    with Progress(len(files), "manifest", "takes") as bar:
        for path in files:
            rel = path.relative_to(folder).as_posix()
            if regex.match(rel) is None:
                raise FactsError(f"{path}: does not match --pattern {pattern!r} (move it, or widen the pattern, "
                                 "e.g. with {_} for a part to ignore)")
            array_names = None
            if path.suffix.lower() == ".npy":
                if fps is None:
                    raise FactsError(f"{path}: a bare array has no frame rate; pass --fps (the rate it was "
                                     "captured at)")
                array_names = _array_names(path, folder, names_files, names)
            row = _row(path, rel, regex, fields, axes, out_dir, array_names, fps)
            if row["take"] in seen:
                raise FactsError(f"{path}: take id {row['take']!r} again (also {seen[row['take']]}); add a field to "
                                 "the pattern")
            seen[row["take"]] = path
            rows.append(row)
            warning = same.add(f"take {row['take']!r} ({rel})", _content_hash(path, array_names, fps),
                               row.get("split"))
            if warning is not None:
                warnings.append(warning)
                if on_warning is not None:
                    on_warning(warning)
            bar.update()
    if not rows:
        raise FactsError(f"{folder}: no animation files ({', '.join(ANIMATION_SUFFIXES)}) in this folder")
    labels = {a: Counter(r[a] for r in rows) for a in axes}
    return FolderScan(tuple(rows), axes, labels, tuple(names_files), tuple(warnings))


def write_folder_manifest(scan: FolderScan, manifest: str | os.PathLike[str]) -> Path:
    """Write ``scan``'s rows as a versioned manifest (schema ``facts.manifest``)."""
    return write_manifest(manifest, [dict(r) for r in scan.rows])
