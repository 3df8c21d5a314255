"""Generic CSV clips, and the delimited-number reading and writing other text formats share.

A generic CSV has one header row of control names and one row per frame. An optional
``time`` column (seconds) gives the frame rate, measured over the whole take; an optional
``frame`` column (frame numbers) is checked and dropped. Both must increase. Without a
``time`` column the rate must be passed as ``fps``. Commas, semicolons and tabs are
recognised from the header; UTF-8 with or without a byte-order mark.

A measured rate within 0.03 % of a standard one (24, 29.97, 30, 60 ...) reads as that one;
any other reads as the shortest decimal the times' precision supports. Writing produces
``time`` (seconds, 9 decimals, so such rates read back) then the controls, comma-delimited
(tab for ``.tsv``). Values use :func:`encode_rows`: ten fixed decimals where that gives the
float32 back exactly, else ``%.9g``, which always does.

Offers :func:`read`, :func:`write`, and for the other text formats :func:`read_text`,
:func:`data_lines`, :func:`sniff_delimiter`, :func:`split_header`, :func:`check_names`,
:func:`parse_numeric_rows` and :func:`encode_rows`. Problems raise
:class:`~facts.toolkit.errors.FormatError` naming file, line and column (columns by name, or
by 1-based number where there is no name).
"""

from __future__ import annotations

import csv
import io
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .atomic import atomic_file
from .clip import Clip
from .errors import FactsError, FormatError
from .timecode import snap_rate

NAME = "csv"
INDEX_COLUMNS = ("time", "frame")
_DELIMITERS = (",", ";", "\t")
_FIXED_LIMIT = 1e5  # |x| below this: fixed decimals stay exact in int64 and float64
_TIME_DECIMALS = 9


def read_text(path: str | os.PathLike[str]) -> str:
    """A text file's contents, UTF-8 with or without a byte-order mark."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise FormatError(path, "no such file") from None
    except OSError as e:
        raise FormatError(path, f"cannot read ({e.strerror})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise FormatError(path, f"not UTF-8 text (byte {e.start})", line=line) from None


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


def split_header(header: str, delimiter: str) -> list[str]:
    """The header's field names, unquoted and stripped of surrounding spaces."""
    return [f.strip() for f in next(csv.reader([header], delimiter=delimiter))]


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
    for r, row in enumerate(csv.reader(lines, delimiter=delimiter)):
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
        if skip and any(line.count(delimiter) != len(columns) - 1 for line in lines):
            raise ValueError("ragged")  # usecols would ignore extra fields: let the slow path say where
        table = np.loadtxt(lines, delimiter=delimiter, dtype=np.float64, comments=None, ndmin=2, quotechar='"',
                           usecols=range(skip, len(columns)) if skip else None)
        if table.shape != (len(lines), len(columns) - skip):
            raise ValueError("shape")
    except ValueError:
        table = _parse_slow(path, lines, line_numbers, delimiter, columns, skip)
    bad = ~np.isfinite(table)
    if bad.any():
        r, c = (int(v) for v in np.argwhere(bad)[0])
        kind = "NaN" if np.isnan(table[r, c]) else "infinite value"
        raise FormatError(path, f"{kind} ({int(bad.sum())} bad cells in all)", line=line_numbers[r],
                          column=columns[c + skip])
    return table


def _digit_tables() -> tuple[np.ndarray, np.ndarray]:
    """ASCII of 0..99999: five zero-padded digits, and the same with leading zeros as 0 bytes."""
    k = np.arange(100000)
    full = np.stack([48 + (k // 10**p) % 10 for p in (4, 3, 2, 1, 0)], axis=1).astype(np.uint8)
    lead = full.copy()
    for j, p in enumerate((4, 3, 2, 1)):
        lead[k < 10**p, j] = 0
    return full, lead


_FULL5, _LEAD5 = _digit_tables()


def _fixed_cells(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ten-decimal text of float32 cells as ``[..., 17]`` bytes (0 = nothing), and a mask of
    the cells where that text reads back as exactly the same float32."""
    with np.errstate(all="ignore"):
        x64 = np.where(np.abs(x) < _FIXED_LIMIT, x.astype(np.float64), 0.0)
        y = x64 * 1e10
        r = np.rint(y)
        # y carries one rounding (relative 2^-53); a cell that close to a .5 tie may round
        # differently from exact decimal formatting, so it goes to the exact %.9g path.
        near_tie = np.abs(np.abs(y - np.floor(y)) - 0.5) <= np.abs(y) * 2.0**-51
        ok = (np.abs(x) < _FIXED_LIMIT) & ~near_tie & ((r / 1e10).astype(np.float32) == x)
    a = np.where(ok, np.abs(r), 0.0).astype(np.int64)
    ip, fp = np.divmod(a, 10**10)
    hi, lo = np.divmod(fp, 10**5)
    out = np.empty(x.shape + (17,), dtype=np.uint8)
    out[..., 0] = np.where(np.signbit(x), ord("-"), 0)
    out[..., 1:6] = np.take(_LEAD5, ip, axis=0)  # np.take: faster than fancy indexing here
    out[..., 6] = ord(".")
    out[..., 7:12] = np.take(_FULL5, hi, axis=0)
    out[..., 12:17] = np.take(_FULL5, lo, axis=0)
    out[~ok] = 0
    return out, ok


def _as_bytes(strings: Sequence[str], width: int | None = None) -> np.ndarray:
    """ASCII strings as a zero-padded ``[n, width]`` uint8 matrix."""
    arr = np.array([s.encode("ascii") for s in strings], dtype=f"S{width}" if width else None)
    w = arr.dtype.itemsize
    return arr.view(np.uint8).reshape(len(strings), w)


def encode_rows(
    values: np.ndarray,
    prefix: Sequence[str] | None = None,
    *,
    sep: str = ",",
    row_start: str = "",
    row_end: str = "\n",
    chunk: int = 16384,
) -> bytes:
    """Delimited text for float32 ``values[rows, cols]``, exact on reading back as float32.

    Each cell is written with ten fixed decimals (as Epic writes Live Link Face) when
    that text parses back to the identical float32, else as ``%.9g`` (nine significant digits
    always do). ``prefix[i]`` (ASCII), when given, starts row ``i`` followed by ``sep``.
    Vectorised with numpy: 100k rows of 61 columns take a second or two.
    """
    values = np.ascontiguousarray(values, dtype=np.float32)
    n_rows, n_cols = values.shape
    parts: list[bytes] = []
    seps = np.frombuffer(sep.encode("ascii"), dtype=np.uint8)
    end = np.frombuffer(row_end.encode("ascii"), dtype=np.uint8)
    start = np.frombuffer(row_start.encode("ascii"), dtype=np.uint8)
    for a in range(0, n_rows, chunk):
        block = values[a : a + chunk]
        n = block.shape[0]
        cells, ok = _fixed_cells(block)
        width = cells.shape[-1]
        if not ok.all():
            rr, cc = np.nonzero(~ok)
            texts = ["%.9g" % v for v in block[rr, cc].astype(np.float64).tolist()]
            cells[rr, cc] = _as_bytes(texts, width)
        pieces = [np.broadcast_to(start, (n, start.size))]
        if prefix is not None:
            pieces += [_as_bytes(prefix[a : a + n]), np.broadcast_to(seps, (n, seps.size))]
        if n_cols:
            with_sep = np.concatenate([cells, np.broadcast_to(seps, (n, n_cols, seps.size))], axis=2)
            body = with_sep.reshape(n, -1)[:, : -seps.size] if seps.size else with_sep.reshape(n, -1)
            pieces.append(body)
        elif prefix is not None:
            pieces.pop()  # no cells: no separator after the prefix
        pieces.append(np.broadcast_to(end, (n, end.size)))
        flat = np.concatenate(pieces, axis=1).ravel()
        parts.append(flat[flat != 0].tobytes())
    return b"".join(parts)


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


def read(path: str | os.PathLike[str], fps: float | None = None) -> Clip:
    """Read a generic CSV clip; ``fps`` gives (or overrides) the rate of the ``time`` column."""
    text = read_text(path)
    header, header_line, lines, numbers = data_lines(text)
    if not header:
        raise FormatError(path, "empty file (no header, zero frames)")
    delim = sniff_delimiter(header)
    fields = split_header(header, delim)
    check_names(path, fields, header_line)
    table = parse_numeric_rows(path, lines, numbers, delim, fields)
    lower = [f.lower() for f in fields]
    index = {name: lower.index(name) for name in INDEX_COLUMNS if name in lower}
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
            raise FormatError(path, "one row cannot give a frame rate: pass the rate (facts convert --in-fps N, facts info --fps N)")
        tcol = index["time"]
        first, last = (row[tcol] for row in csv.reader([lines[0], lines[-1]], delimiter=delim))
        fps = _rate_from_times(table[:, tcol], first, last)
    if "time" in index:
        extras["csv_time_offset"] = float(table[0, index["time"]])
    keep = [i for i in range(len(fields)) if i not in index.values()]
    if not keep:
        raise FormatError(path, "no control columns besides time/frame", line=header_line)
    return Clip(table[:, keep], tuple(fields[i] for i in keep), float(fps), None, Path(path), extras)


def write(clip: Clip, path: str | os.PathLike[str]) -> Path:
    """Write ``clip`` as CSV (``time`` then controls; tab-delimited for ``.tsv``)."""
    path = Path(path)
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
    times = offset + np.arange(clip.n_frames, dtype=np.float64) / clip.fps
    prefix = [f"{t:.{_TIME_DECIMALS}f}" for t in times.tolist()]
    body = encode_rows(clip.values, prefix, sep=delim)
    with atomic_file(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(head.getvalue().encode("utf-8"))
            f.write(body)
    return path
