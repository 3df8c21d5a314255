"""Manifests: the list of takes a batch job works on, as CSV or JSON Lines.

A manifest has one row per take. Reserved columns (``RESERVED``): ``take`` (unique id,
required), ``animation`` (required), and the optional ``audio``, ``aligned`` (the aligned
``.npz`` that ``facts align --manifest`` writes and ``facts build-dataset`` reads),
``textgrid``, ``transcript``, ``sentence``, ``pair_group``, ``split`` (``train``/``val``/
``test``), ``warp``, ``offset`` (audio start offset in seconds), and for a take whose file
holds no names or rate (a bare ``.npy`` array) ``names`` (a column order such as ``arkit``, or
a names file relative to the manifest) and ``fps``. Every other column is a style axis
(``emotion``, ``actor``, ...). Paths are relative to the manifest's folder.

Take ids name output files (``OUT/<take>.aligned.npz``, ``OUT/<take>.csv``), so they must be
plain file names: no ``/`` or ``\\``, not ``.`` or ``..``, no leading dot, no NUL or other
control characters (:func:`check_take_id`). :func:`output_path` builds a batch output path
and checks it stays inside the output folder.

CSV manifests may start with a ``# facts.manifest 1`` line and JSONL manifests with a
``{"schema": "facts.manifest", "version": 1}`` line; :func:`write_manifest` writes them, and
readers refuse other versions. :func:`row_record` turns a row back into columns with its paths
relative to another folder, so a job can write a filled-in copy of a manifest elsewhere.
:func:`is_manifest_file` tells a manifest from a take by its name and first line only.
A manifest is a regular file of at most :data:`facts.toolkit.limits.MAX_MANIFEST_BYTES`; its
JSON lines are read by :func:`facts.toolkit.json_input.loads` (bounded nesting).
Problems raise :class:`FormatError` naming the manifest line and column.
"""

from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from facts.toolkit import limits
from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FactsError, FormatError, SchemaVersionError
from facts.toolkit.input_files import read_head, read_input
from facts.toolkit.json_input import loads
from facts.toolkit.limits import check_fps
from facts.toolkit.name_orders import ORDERS

SCHEMA = "facts.manifest"
VERSION = 1
KNOWN_VERSIONS = (1,)
PATH_COLUMNS = ("animation", "audio", "aligned", "textgrid", "warp")
TEXT_COLUMNS = ("transcript", "sentence", "pair_group", "split", "offset", "names", "fps")
RESERVED = ("take",) + PATH_COLUMNS + TEXT_COLUMNS
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class ManifestRow:
    """One take. ``line`` is the 1-based line in the manifest file (for messages)."""

    line: int
    take: str
    animation: Path
    audio: Path | None = None
    aligned: Path | None = None
    textgrid: Path | None = None
    warp: Path | None = None
    transcript: str | None = None
    sentence: str | None = None
    pair_group: str | None = None
    split: str | None = None
    offset: float = 0.0
    styles: dict[str, str] = field(default_factory=dict)
    names: str | None = None
    fps: float | None = None


@dataclass(frozen=True)
class Manifest:
    """The rows of a manifest file and the style axes (non-reserved columns) in file order."""

    path: Path
    rows: tuple[ManifestRow, ...]
    style_axes: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.rows)

    def error(self, row: ManifestRow, message: str, column: str | None = None) -> FormatError:
        """A :class:`FormatError` pointing at ``row``'s line (and ``column``)."""
        return FormatError(self.path, message, line=row.line, column=column)


def check_take_id(take: str) -> str | None:
    """Why ``take`` cannot name a file inside an output folder, or None when it can."""
    if not take:
        return "empty take id"
    if any(c in take for c in "/\\"):
        return f"take id {take!r} holds a path separator; take ids must be plain names (they name output files)"
    if take in (".", ".."):
        return f"take id {take!r} is not a plain name (they name output files)"
    if take.startswith("."):
        return f"take id {take!r} starts with a dot; take ids name output files, which must not be hidden"
    if any(ord(c) < 32 or ord(c) == 127 for c in take):
        return f"take id {take!r} holds a control character (NUL, tab, newline ...)"
    if (len(take) > 1 and take[1] == ":" and take[0].isalpha()) or Path(take).is_absolute():
        return f"take id {take!r} looks like an absolute path; take ids must be plain names"
    return None


def output_path(out_dir: str | os.PathLike[str], take: str, suffix: str) -> Path:
    """``out_dir/<take><suffix>``, refusing any take id that would land outside ``out_dir``."""
    out_dir = Path(out_dir)
    problem = check_take_id(take)
    path = out_dir / f"{take}{suffix}"
    if problem is None and path.resolve().parent != out_dir.resolve():
        problem = f"take id {take!r} would write outside {out_dir}"
    if problem is not None:
        raise FactsError(problem)
    return path


def is_manifest_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` (an existing regular file) is a manifest rather than a take: a
    ``.jsonl``/``.ndjson`` name, or a ``.csv`` whose first row (in its first 64 kB) names
    both ``take`` and ``animation`` columns. Reads no more than those 64 kB."""
    path = Path(path)
    if path.suffix.lower() in (".jsonl", ".ndjson"):
        return True
    if path.suffix.lower() != ".csv":
        return False
    text = read_head(path, 1 << 16).decode("utf-8-sig", errors="replace")
    for line in text.splitlines():
        if line.strip() and not line.startswith("#"):
            cols = [c.strip() for c in line.replace(";", ",").replace("\t", ",").split(",")]
            return "take" in cols and "animation" in cols
    return False


def _records(path: Path, text: str) -> tuple[list[tuple[int, dict[str, str]]], list[str]]:
    """(line, record) pairs and the column names in file order."""
    lines = text.splitlines()
    first = next((i for i, line in enumerate(lines) if line.strip()), None)
    if first is None:
        raise FormatError(path, "the manifest is empty")
    if path.suffix.lower() in (".jsonl", ".json", ".ndjson"):
        records: list[tuple[int, dict[str, str]]] = []
        columns: list[str] = []
        for i, raw in enumerate(lines, start=1):
            if not raw.strip():
                continue
            obj = loads(raw, path, "the line", line=i)
            if not isinstance(obj, dict):
                raise FormatError(path, "each line must be a JSON object", line=i)
            if "schema" in obj and i == first + 1:
                _check_version(path, obj.get("schema"), obj.get("version"), i)
                continue
            rec = {}
            for k, v in obj.items():
                if k not in columns:
                    columns.append(k)
                rec[str(k)] = "" if v is None else str(v)
            records.append((i, rec))
        return records, columns
    start = first
    if lines[first].lstrip().startswith("#"):
        parts = lines[first].lstrip("# \t").split()
        if len(parts) >= 2 and parts[0] == SCHEMA:
            _check_version(path, parts[0], parts[1], first + 1)
        start = first + 1
    body = "\n".join(lines[start:])
    try:
        dialect = csv.Sniffer().sniff(body.split("\n", 1)[0], delimiters=",;\t")
    except csv.Error:
        dialect = csv.excel
    reader = csv.reader(io.StringIO(body), dialect)
    try:
        rows = list(reader)
    except csv.Error as e:
        raise FormatError(path, f"not readable as CSV ({e})", line=start + reader.line_num) from None
    if not rows:
        raise FormatError(path, "the manifest has no header row")
    header = [h.strip() for h in rows[0]]
    records = []
    for j, cells in enumerate(rows[1:], start=start + 2):
        if not any(c.strip() for c in cells):
            continue
        if len(cells) != len(header):
            raise FormatError(path, f"{len(cells)} cells but the header has {len(header)}", line=j)
        records.append((j, {h: c.strip() for h, c in zip(header, cells)}))
    return records, header


def _check_version(path: Path, schema: object, version: object, line: int) -> None:
    if schema != SCHEMA:
        raise FormatError(path, f"schema {schema!r} is not {SCHEMA!r}", line=line)
    try:
        v = int(str(version))
    except ValueError:
        raise FormatError(path, f"bad schema version {version!r}", line=line) from None
    if v not in KNOWN_VERSIONS:
        raise SchemaVersionError(path, SCHEMA, v, KNOWN_VERSIONS)


def read_manifest(path: str | os.PathLike[str]) -> Manifest:
    """Read a CSV or JSONL manifest; resolve paths against its folder; check ids and splits."""
    path = Path(path)
    data = read_input(path, "manifest file", limits.MAX_MANIFEST_BYTES)
    nul = data.find(b"\x00")
    if nul >= 0:
        raise FormatError(path, "a binary file (it holds NUL bytes), not a manifest", line=data[:nul].count(b"\n") + 1)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise FormatError(path, f"cannot read the manifest: not UTF-8 (byte {e.start})",
                          line=data[:e.start].count(b"\n") + 1) from None
    records, columns = _records(path, text)
    if not records:
        raise FormatError(path, "the manifest lists no takes")
    for required in ("take", "animation"):
        if required not in columns:
            raise FormatError(path, f"missing required column {required!r} (columns: {', '.join(columns)})")
    axes = tuple(c for c in columns if c not in RESERVED)
    base = path.parent
    seen: dict[str, int] = {}
    rows = []
    for line, rec in records:
        take = rec.get("take", "")
        problem = check_take_id(take)
        if problem is not None:
            raise FormatError(path, problem, line=line, column="take")
        if take in seen:
            raise FormatError(path, f"duplicate take id {take!r} (first on line {seen[take]})", line=line,
                              column="take")
        seen[take] = line
        paths: dict[str, Path | None] = {}
        for col in PATH_COLUMNS:
            value = rec.get(col, "")
            paths[col] = (base / value) if value else None
        if paths["animation"] is None:
            raise FormatError(path, "empty animation path", line=line, column="animation")
        split = rec.get("split", "") or None
        if split is not None and split not in SPLITS:
            raise FormatError(path, f"split {split!r} is not one of {', '.join(SPLITS)}", line=line, column="split")
        offset_s = rec.get("offset", "") or "0"
        try:
            offset = float(offset_s)
        except ValueError:
            raise FormatError(path, f"offset {offset_s!r} is not a number of seconds", line=line,
                              column="offset") from None
        names = rec.get("names") or None
        if names is not None and names.strip().lower() not in ORDERS:
            names = str(base / names)
        fps_s = rec.get("fps", "") or None
        fps = None
        if fps_s is not None:
            try:
                fps = float(fps_s)
                check_fps(fps, "fps")
            except (ValueError, FactsError):
                raise FormatError(path, f"fps {fps_s!r} is not a frame rate (a number above 0)", line=line,
                                  column="fps") from None
        styles = {}
        for axis in axes:
            value = rec.get(axis, "")
            if not value:
                raise FormatError(path, f"empty value for style axis {axis!r}", line=line, column=axis)
            styles[axis] = value
        rows.append(
            ManifestRow(
                line=line,
                take=take,
                animation=paths["animation"],
                audio=paths["audio"],
                aligned=paths["aligned"],
                textgrid=paths["textgrid"],
                warp=paths["warp"],
                transcript=rec.get("transcript") or None,
                sentence=rec.get("sentence") or None,
                pair_group=rec.get("pair_group") or None,
                split=split,
                offset=offset,
                styles=styles,
                names=names,
                fps=fps,
            )
        )
    return Manifest(path=path, rows=tuple(rows), style_axes=axes)


def row_record(row: ManifestRow, base: str | os.PathLike[str], **changes: object) -> dict[str, object]:
    """``row`` as a column dict for :func:`write_manifest` in folder ``base``: its paths made relative to
    ``base`` (forward slashes), ``changes`` (column -> value) applied over it."""
    base = Path(base)
    record: dict[str, object] = {"take": row.take}
    for col in PATH_COLUMNS:
        value = changes.pop(col, getattr(row, col))
        if value is not None:
            record[col] = Path(os.path.relpath(Path(value).absolute(), base.absolute())).as_posix()
    for col in ("transcript", "sentence", "pair_group", "split"):
        value = getattr(row, col)
        if value is not None:
            record[col] = value
    if row.offset:
        record["offset"] = repr(row.offset)
    if row.names is not None:
        record["names"] = row.names if row.names.lower() in ORDERS else \
            Path(os.path.relpath(Path(row.names).absolute(), base.absolute())).as_posix()
    if row.fps is not None:
        record["fps"] = repr(row.fps)
    record.update(row.styles)
    record.update(changes)
    return record


def write_manifest(path: str | os.PathLike[str], rows: list[dict[str, object]]) -> Path:
    """Write rows (dicts of column -> value; paths already relative) as a versioned CSV.

    Columns: the reserved ones present, in ``RESERVED`` order, then the others in first-seen
    order. ``.jsonl`` paths are written as JSON Lines instead.
    """
    path = Path(path)
    if not rows:
        raise FormatError(path, "refusing to write a manifest with no takes")
    present = [c for c in RESERVED if any(c in r for r in rows)]
    others: list[str] = []
    for r in rows:
        others += [k for k in r if k not in RESERVED and k not in others]
    columns = present + others
    with atomic_file(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            if path.suffix.lower() in (".jsonl", ".json", ".ndjson"):
                f.write(json.dumps({"schema": SCHEMA, "version": VERSION}) + "\n")
                for r in rows:
                    f.write(json.dumps({c: str(r[c]) for c in columns if c in r and r[c] is not None}) + "\n")
            else:
                f.write(f"# {SCHEMA} {VERSION}\n")
                w = csv.writer(f, lineterminator="\n")
                w.writerow(columns)
                for r in rows:
                    w.writerow(["" if r.get(c) is None else str(r.get(c)) for c in columns])
    return path
