"""Generic CSV clips, and the delimited-number reading and writing other text formats share.

A generic CSV has one header row of control names and one row per frame. An optional
``time`` column (seconds) gives the frame rate, measured over the whole take; an optional
``frame`` column (frame numbers) is checked and dropped, and so is MediaPipe's ``_neutral``
column, so MediaPipe Face Landmarker blendshape CSVs (category names as the header) read as
ARKit. Both must increase. Without a
``time`` column the rate must be passed as ``fps``. Commas, semicolons and tabs are
recognised from the header; UTF-8 with or without a byte-order mark; LF or CRLF line ends
(a file of CR-only line ends, as classic Mac OS wrote them, is refused with a hint). A field
the ``csv`` module cannot take (over its 131,072-character limit, a stray line break in an
unquoted field) is a :class:`~facts.toolkit.errors.FormatError` naming the line.

A measured rate within 0.03 % of a standard one (24, 29.97, 30, 60 ...) reads as that one;
any other reads as the shortest decimal the times' precision supports. Writing produces
``time`` (seconds, 9 decimals, so such rates read back) then the controls, comma-delimited
(tab for ``.tsv``). Values use :func:`encode_rows`: ten fixed decimals where that gives the
float32 back exactly, else ``%.9g``, which always does.

Offers :func:`read`, :func:`write`, and for the other text formats :func:`read_text`,
:func:`data_lines`, :func:`check_line_ends`, :func:`csv_rows`, :func:`sniff_delimiter`,
:func:`split_header`, :func:`check_names`,
:func:`parse_numeric_rows` and :func:`encode_rows`. Problems raise
:class:`~facts.toolkit.errors.FormatError` naming file, line and column (columns by name, or
by 1-based number where there is no name).
"""

from __future__ import annotations

import csv
import io
import os
import re
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from . import limits
from .clip import ROW_TIMES_KEY, Clip
from .errors import FactsError, FormatError
from .input_files import read_input
from .lost import DEFAULT_POLICY, LOST_KEY, POLICY_KEY, check_policy, fill_lost, lost_mask
from .name_orders import DROPPED
from .number_text import encode_rows
from .source_text import SOURCE_KEY, SourceText, write_text_clip
from .timecode import snap_rate

NAME = "csv"
INDEX_COLUMNS = ("time", "frame")
_DELIMITERS = (",", ";", "\t")
_TIME_DECIMALS = 9


def read_text_bom(path: str | os.PathLike[str]) -> tuple[str, bool]:
    """A text file's contents (UTF-8 with or without a byte-order mark) and whether it had one."""
    data = read_input(path, "file", limits.MAX_TEXT_BYTES)
    try:
        return data.decode("utf-8-sig"), data.startswith(b"\xef\xbb\xbf")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise FormatError(path, f"not UTF-8 text (byte {e.start})", line=line) from None


def read_text(path: str | os.PathLike[str]) -> str:
    """A text file's contents, UTF-8 with or without a byte-order mark."""
    return read_text_bom(path)[0]


def check_line_ends(path: str | os.PathLike[str] | None, text: str) -> None:
    """Refuse text whose lines end in CR alone (it would read as one endless line)."""
    if "\r" in text.rstrip("\r") and "\n" not in text:
        raise FormatError(path, "its lines end in carriage returns (CR) alone, as classic Mac OS wrote them; "
                          "facts reads LF or CRLF line ends: convert it (e.g. tr '\\r' '\\n')", line=1)


def csv_rows(path: str | os.PathLike[str] | None, lines: Sequence[str], delimiter: str,
             line_numbers: Sequence[int] | None = None) -> Iterator[list[str]]:
    """The fields of each of ``lines`` (``csv`` quoting rules); a line the ``csv`` module
    refuses is a :class:`FormatError` naming it (``line_numbers``: each line's number)."""
    reader = csv.reader(lines, delimiter=delimiter)
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as e:
            k = max(reader.line_num, 1) - 1
            line = line_numbers[k] if line_numbers is not None and k < len(line_numbers) else None
            raise FormatError(path, f"not readable as CSV ({e})", line=line) from None
        yield row


def data_lines(text: str) -> tuple[str, int, list[str], list[int]]:
    """Split text into its header, the header's line number, the non-blank rows after it and
    their 1-based line numbers (blank lines are skipped but still counted)."""
    lines = [ln[:-1] if ln.endswith("\r") else ln for ln in text.split("\n")]
    numbered = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip()]
    if not numbered:
        return "", 0, [], []
    header_line, header = numbered[0]
    rows = numbered[1:]
    return header, header_line, [r for _, r in rows], [n for n, _ in rows]


def sniff_delimiter(header: str) -> str:
    """The delimiter (comma, semicolon or tab) that splits ``header`` into the most fields
    (ignoring any inside quoted names; ties go to the comma)."""
    bare = re.sub(r'"[^"]*"', "", header)
    counts = {d: bare.count(d) for d in _DELIMITERS}
    best = max(_DELIMITERS, key=lambda d: counts[d])
    return best if counts[best] else ","


def split_header(header: str, delimiter: str, path: str | os.PathLike[str] | None = None,
                 line: int | None = None) -> list[str]:
    """The header's field names, unquoted and stripped of surrounding spaces (``path`` and
    ``line`` name it when the ``csv`` module refuses it)."""
    row = next(csv_rows(path, [header], delimiter, None if line is None else [line]), [])
    return [f.strip() for f in row]


def check_names(path: str | os.PathLike[str] | None, names: Sequence[str], line: int | None,
                first_column: int = 1) -> None:
    """Raise :class:`FormatError` for an empty or repeated name (line, column named)."""
    seen: dict[str, int] = {}
    for i, name in enumerate(names):
        col = first_column + i
        if not name:
            raise FormatError(path, "empty column name", line=line, column=col)
        if name in seen:
            raise FormatError(path, f"duplicate column name (also column {seen[name]})", line=line, column=name)
        seen[name] = col


def _parse_slow(path: str | os.PathLike[str] | None, lines: Sequence[str], line_numbers: Sequence[int],
                delimiter: str, columns: Sequence[str], skip: int) -> np.ndarray:
    """Cell-by-cell parse: returns the table or raises naming the first bad line and column."""
    out = np.empty((len(lines), len(columns) - skip), dtype=np.float64)
    for r, row in enumerate(csv_rows(path, lines, delimiter, line_numbers)):
        line = line_numbers[r]
        if len(row) < len(columns):
            raise FormatError(path, f"ragged row: {len(row)} fields where the header has {len(columns)}",
                              line=line, column=columns[len(row)])
        if len(row) > len(columns):
            raise FormatError(path, f"ragged row: {len(row)} fields where the header has {len(columns)}",
                              line=line, column=len(columns) + 1)
        for c in range(skip, len(row)):
            cell = row[c]
            try:
                if "_" in cell:  # Python's float() accepts 1_000; no CSV writer means that
                    raise ValueError
                out[r, c - skip] = float(cell)
            except ValueError:
                what = "empty cell" if not cell.strip() else f"not a number: {cell.strip()!r}"
                raise FormatError(path, what, line=line, column=columns[c]) from None
    return out


def parse_numeric_rows(
    path: str | os.PathLike[str] | None,
    lines: Sequence[str],
    line_numbers: Sequence[int],
    delimiter: str,
    columns: Sequence[str],
    skip: int = 0,
) -> np.ndarray:
    """Parse delimited numeric rows into float64 ``[rows, len(columns) - skip]``.

    ``columns`` names every field of a row; the first ``skip`` are not numbers and are left
    out (Live Link Face's timecode). Uses numpy's C parser and, only when it refuses, a
    careful parse that names the line and column of the first ragged row or non-numeric
    cell. NaN and infinities are refused too.
    """
    if not lines:
        raise FormatError(path, "no data rows after the header (zero frames)")
    try:
        # usecols would ignore extra fields: let the slow path say where. A row with too few
        # fields makes loadtxt fail, so the total count shows any row with too many.
        if skip and "\n".join(lines).count(delimiter) != len(lines) * (len(columns) - 1):
            raise ValueError("ragged")
        table = np.loadtxt(lines, delimiter=delimiter, dtype=np.float64, comments=None, ndmin=2, quotechar='"',
                           usecols=range(skip, len(columns)) if skip else None)
        if table.shape != (len(lines), len(columns) - skip):
            raise ValueError("shape")
    except ValueError:
        table = _parse_slow(path, lines, line_numbers, delimiter, columns, skip)
    _check_cells(path, table, line_numbers, columns, skip)
    return table


def _check_cells(path: str | os.PathLike[str] | None, table: np.ndarray, line_numbers: Sequence[int],
                 columns: Sequence[str], skip: int) -> None:
    """Refuse NaN, infinities and values float32 cannot hold, naming line, frame and column."""
    with np.errstate(invalid="ignore", over="ignore"):
        bad = ~np.isfinite(table.astype(np.float32))  # float32 rounds 1e40 to infinity
    if bad.any():
        r, c = (int(v) for v in np.argwhere(bad)[0])
        x = table[r, c]
        kind = "NaN" if np.isnan(x) else "infinite value" if np.isinf(x) else f"{x:g} is too large for float32"
        raise FormatError(path, f"{kind} ({int(bad.sum())} bad cells in all)", line=line_numbers[r], frame=r,
                          column=columns[c + skip])


def _is_lost(path: str | os.PathLike[str] | None, line: str, number: int, delimiter: str, n_fields: int,
             keep: Sequence[int]) -> bool:
    """Whether a row is empty apart from the fields in ``keep`` (time, timecode, count)."""
    cells = next(csv_rows(path, [line], delimiter, [number])) if '"' in line else line.split(delimiter)
    if len(cells) > n_fields:
        return False
    return all(not cell.strip() for i, cell in enumerate(cells) if i not in keep)


def parse_rows_with_lost(
    path: str | os.PathLike[str] | None,
    lines: Sequence[str],
    line_numbers: Sequence[int],
    delimiter: str,
    columns: Sequence[str],
    keep: Sequence[int],
    skip: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`parse_numeric_rows` that also accepts lost rows: rows empty apart from the
    fields ``keep`` (indices into ``columns``). Returns the table (lost rows NaN outside the
    ``keep`` fields) and a bool ``[rows]`` mask of the lost rows."""
    try:
        return parse_numeric_rows(path, lines, line_numbers, delimiter, columns, skip), np.zeros(len(lines), bool)
    except FormatError:
        # Only a file that does not parse as a plain table is searched for lost rows.
        lost = np.array([_is_lost(path, line, n, delimiter, len(columns), keep)
                         for line, n in zip(lines, line_numbers)], bool)
        if not lost.any():
            raise
    if lost.all():
        raise FormatError(path, f"every frame is lost (the capture never tracked a face; {len(lines)} rows)",
                          line=line_numbers[0])
    numbers = np.asarray(line_numbers)
    table = np.full((len(lines), len(columns) - skip), np.nan)
    good = np.flatnonzero(~lost)
    try:
        table[good] = parse_numeric_rows(path, [lines[i] for i in good], numbers[good].tolist(), delimiter, columns,
                                         skip)
    except FormatError as e:
        if e.frame is None:
            raise
        raise FormatError(path, e.reason, line=e.line, frame=int(good[e.frame]), column=e.column) from None
    kept = [k for k in keep if k >= skip]
    for i in np.flatnonzero(lost).tolist():
        cells = next(csv_rows(path, [lines[i]], delimiter, [int(numbers[i])]))
        for k in kept:
            cell = cells[k] if k < len(cells) else ""
            try:
                table[i, k - skip] = float(cell)
            except ValueError:
                what = "empty cell" if not cell.strip() else f"not a number: {cell.strip()!r}"
                raise FormatError(path, f"{what} in a lost row (a row of only the time)", line=int(numbers[i]),
                                  column=columns[k]) from None
    _check_cells(path, table[:, [k - skip for k in kept]], numbers[:].tolist(), [columns[k] for k in kept], 0)
    return table, lost


def _rate_from_times(times: np.ndarray, first: str, last: str) -> float:
    """The frame rate a strictly increasing time column implies, tidied by its precision."""
    span = float(times[-1] - times[0])

    def decimals(s: str) -> int:
        s = s.strip().strip('"')
        if "e" in s.lower():
            return 12
        return len(s.split(".", 1)[1]) if "." in s else 0

    quantum = 0.5 * 10.0 ** -decimals(first) + 0.5 * 10.0 ** -decimals(last)
    measured = (len(times) - 1) / span
    return snap_rate(measured, decimal_tol=max(2 * quantum / span, 1e-12))


def read(path: str | os.PathLike[str], fps: float | None = None, lost: str = DEFAULT_POLICY) -> Clip:
    """Read a generic CSV clip; ``fps`` gives (or overrides) the rate of the ``time`` column;
    ``lost`` fills rows empty apart from the time (see :mod:`facts.toolkit.lost`)."""
    check_policy(lost)
    text, bom = read_text_bom(path)
    check_line_ends(path, text)
    header, header_line, lines, numbers = data_lines(text)
    if not header:
        raise FormatError(path, "empty file (no header, zero frames)")
    delim = sniff_delimiter(header)
    fields = split_header(header, delim, path, header_line)
    check_names(path, fields, header_line)
    lower = [f.lower() for f in fields]
    index = {name: lower.index(name) for name in INDEX_COLUMNS if name in lower}
    table, lost_rows = parse_rows_with_lost(path, lines, numbers, delim, fields, tuple(index.values()))
    for name, col in index.items():
        d = np.diff(table[:, col])
        if (d <= 0).any():
            r = int(np.argmax(d <= 0)) + 1
            raise FormatError(path, f"{name} does not increase ({table[r, col]:g} after {table[r - 1, col]:g}): "
                              "rows must be in time order", line=numbers[r], column=fields[col])
    extras: dict = {}
    if fps is None:
        if "time" not in index:
            raise FormatError(path, "no 'time' column to give the frame rate: pass the rate "
                              "(facts convert --in-fps N, facts info --fps N)")
        if len(lines) < 2:
            raise FormatError(path, "one row cannot give a frame rate: pass the rate "
                              "(facts convert --in-fps N, facts info --fps N)")
        tcol = index["time"]
        first, last = (row[tcol] for row in csv_rows(path, [lines[0], lines[-1]], delim, [numbers[0], numbers[-1]]))
        fps = _rate_from_times(table[:, tcol], first, last)
    if "time" in index:
        times = table[:, index["time"]]
        extras["csv_time_offset"] = float(times[0])
        extras[ROW_TIMES_KEY] = times - times[0]
    # MediaPipe's "_neutral" score is not a rig control: its blendshape CSVs read as ARKit.
    keep = [i for i in range(len(fields)) if i not in index.values() and fields[i] not in DROPPED]
    if not keep:
        raise FormatError(path, "no control columns besides time/frame", line=header_line)
    values = table[:, keep]
    if lost_rows.any():
        values = fill_lost(values, lost_rows, lost, path, numbers)
        extras[LOST_KEY] = lost_rows
        extras[POLICY_KEY] = lost
    names = tuple(fields[i] for i in keep)
    clip = Clip(values, names, float(fps), None, Path(path), extras)
    clip.extras[SOURCE_KEY] = SourceText(NAME, text, bom, np.asarray(numbers, np.int64) - 1,
                                         delim, tuple(keep), names, clip.values.copy(), lost_rows)
    return clip


def write(clip: Clip, path: str | os.PathLike[str]) -> Path:
    """Write ``clip`` as CSV (``time`` then controls; tab-delimited for ``.tsv``); a clip read
    from a CSV with the same controls and frames is written back as that file with only the
    changed cells re-encoded (:mod:`facts.toolkit.source_text`)."""
    return write_text_clip(clip, Path(path), NAME, _layout_bytes)


def _layout_bytes(clip: Clip, path: Path) -> bytes:
    """The file in our own layout; lost frames become rows of only the time."""
    clash = [n for n in clip.names if n.strip().lower() in INDEX_COLUMNS]
    if clash:
        raise FactsError(f"{path}: control {clash[0]!r} would be read back as the CSV time/frame column; rename it")
    delim = "\t" if path.suffix.lower() == ".tsv" else ","
    bad = [n for n in clip.names if n != n.strip() or "\n" in n or "\r" in n]
    if bad:
        raise FactsError(f"{path}: control name {bad[0]!r} has surrounding spaces or a line break; rename it")
    head = io.StringIO()
    csv.writer(head, delimiter=delim, lineterminator="\n").writerow(("time",) + clip.names)
    offset = float(clip.extras.get("csv_time_offset", 0.0))
    times = offset + clip.row_times()
    prefix = [f"{t:.{_TIME_DECIMALS}f}" for t in times.tolist()]
    lost = lost_mask(clip.extras, clip.n_frames)
    body = encode_rows(clip.values, prefix, sep=delim)
    if lost.any():
        rows = body.split(b"\n")
        for i in np.flatnonzero(lost).tolist():
            rows[i] = (prefix[i] + delim * clip.n_controls).encode("ascii")
        body = b"\n".join(rows)
    return head.getvalue().encode("utf-8") + body
