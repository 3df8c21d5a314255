"""A manifest from a folder of takes: style labels from the path, audio and TextGrids paired.

A pattern such as ``{actor}/{emotion}/{take}.csv`` says how a take's path (relative to the
folder, ``/``-separated) spells its labels: every ``{name}`` matches one path part or a
piece of one (no ``/``), literal text must match exactly, ``{_}`` matches anything and is
ignored. ``{take}`` is the take's own name; names that are manifest columns (``sentence``,
``split``, ``pair_group``, ``transcript``) fill those columns; every other name is a style
axis. The take id is ``{take}`` when the pattern has only that, else the placeholders' values
joined by ``-`` in pattern order (``A-happy-001``), so takes of the same name under different
actors stay apart.

Every file with an animation extension (``.csv``, ``.tsv``, ``.txt``, ``.json``, ``.npz``;
not ``*.aligned.npz``, not the manifest being written) must match the pattern: one that does
not is an error naming it, so a misplaced take is never silently left out. A take pairs
with a WAV and a TextGrid of the same name in the same folder when present (``audio`` and
``textgrid`` columns) and is then given an ``aligned`` path beside it (``NAME.aligned.npz``,
what ``facts align --manifest`` writes and ``facts build-dataset`` reads).

Offers :func:`scan_folder` (returns a :class:`FolderScan`), :func:`write_folder_manifest` and
:func:`compile_pattern`.
Raises :class:`~facts.toolkit.errors.FactsError` for a bad pattern, an unmatched file,
duplicate take ids or a folder with no takes.
"""

from __future__ import annotations

import os
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from .errors import FactsError
from .manifest import RESERVED, write_manifest

ANIMATION_SUFFIXES = (".csv", ".tsv", ".txt", ".json", ".npz")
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

    def summary_lines(self) -> list[str]:
        """Takes, pairings and labels per axis, as ``facts manifest`` prints them."""
        audio = sum(1 for r in self.rows if "audio" in r)
        grids = sum(1 for r in self.rows if "textgrid" in r)
        lines = [f"{len(self.rows)} takes ({audio} with audio, {grids} with a TextGrid)"]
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


def _candidates(folder: Path, skip: Path | None) -> list[Path]:
    files = []
    for dirpath, dirnames, filenames in os.walk(folder):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in sorted(filenames):
            p = Path(dirpath) / name
            lower = name.lower()
            if name.startswith(".") or lower.endswith(".aligned.npz") or not lower.endswith(ANIMATION_SUFFIXES):
                continue
            if skip is not None and p.resolve() == skip:
                continue
            files.append(p)
    return files


def _partner(path: Path, suffixes: tuple[str, ...]) -> Path | None:
    """A file beside ``path`` with the same stem and one of ``suffixes`` (any case)."""
    for sibling in path.parent.iterdir():
        if sibling.stem == path.stem and sibling.suffix.lower() in suffixes and sibling.is_file():
            return sibling
    return None


def scan_folder(folder: str | os.PathLike[str], pattern: str, manifest: str | os.PathLike[str]) -> FolderScan:
    """Walk ``folder`` for takes matching ``pattern``; rows are relative to ``manifest``'s folder."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FactsError(f"{folder}: no such folder")
    regex, names = compile_pattern(pattern)
    out_dir = Path(manifest).resolve().parent
    axes = tuple(n for n in names if n != "take" and n not in _COLUMN_FIELDS)
    rows: list[dict[str, str]] = []
    seen: dict[str, Path] = {}
    for path in _candidates(folder, Path(manifest).resolve()):
        rel = path.relative_to(folder).as_posix()
        m = regex.match(rel)
        if m is None:
            raise FactsError(f"{path}: does not match --pattern {pattern!r} (move it, or widen the pattern, "
                             "e.g. with {_} for a part to ignore)")
        values = m.groupdict()
        take = values["take"] if names == ("take",) else "-".join(values[n] for n in names)
        if take in seen:
            raise FactsError(f"{path}: take id {take!r} again (also {seen[take]}); add a field to the pattern")
        seen[take] = path
        row = {"take": take, "animation": os.path.relpath(path.resolve(), out_dir)}
        for column, suffixes in (("audio", AUDIO_SUFFIXES), ("textgrid", TEXTGRID_SUFFIXES)):
            partner = _partner(path, suffixes)
            if partner is not None:
                row[column] = os.path.relpath(partner.resolve(), out_dir)
        if "audio" in row or "textgrid" in row:
            row["aligned"] = os.path.relpath(path.resolve().with_name(path.stem + ".aligned.npz"), out_dir)
        row.update({n: values[n] for n in names if n in _COLUMN_FIELDS})
        row.update({n: values[n] for n in axes})
        rows.append(row)
    if not rows:
        raise FactsError(f"{folder}: no animation files ({', '.join(ANIMATION_SUFFIXES)}) in this folder")
    labels = {a: Counter(r[a] for r in rows) for a in axes}
    return FolderScan(tuple(rows), axes, labels)


def write_folder_manifest(scan: FolderScan, manifest: str | os.PathLike[str]) -> Path:
    """Write ``scan``'s rows as a versioned manifest (schema ``facts.manifest``)."""
    return write_manifest(manifest, [dict(r) for r in scan.rows])
