"""Epic Live Link Face CSV: ``Timecode``, ``BlendShapeCount``, 52 ARKit shapes, 9 rotations.

Each row is stamped ``HH:MM:SS:FF.fff`` on a 60 fps timecode base (see
:mod:`facts.toolkit.timecode`). The row rate comes from the timecodes' spacing (over the
whole take when rows are evenly spaced, the median spacing when some were dropped), snapped
to a standard rate: Epic's 30 Hz takes advance about two base frames a row. A single row
reads at the base rate unless ``fps`` is given. The clip keeps the file's own column names
and order, its first timecode as ``start_timecode`` and every row's timecode in
``extras["llf_timecodes"]``, so writing what was read gives the same file content back.

Writing accepts any clip whose controls are the ARKit-52 shapes under any common spelling
(``mouthSmileLeft``, ``MouthSmileLeft``, ``mouthSmile_L``), optionally with the rotation
columns (written as 0 when absent). It writes Epic's header and column order, the kept
timecodes or new ones from the clip's rate and start timecode, and values with ten decimals
where exact (see :func:`facts.toolkit.format_csv.encode_rows`).

Offers :func:`read`, :func:`write`, :func:`sniff`. Raises
:class:`~facts.toolkit.errors.FormatError` naming file, line and column.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from . import rigs
from .arkit import LIVE_LINK_FACE_ORDER, LIVE_LINK_FACE_ROTATIONS
from .atomic import atomic_file
from .clip import Clip
from .errors import FactsError, FormatError
from .format_csv import check_names, data_lines, encode_rows, parse_numeric_rows, read_text, split_header
from .timecode import (TimecodeError, format_timecodes, infer_base_rate, parse_timecodes, snap_rate,
                       timecodes_to_frames)

NAME = "livelinkface"
TIMECODES_KEY = "llf_timecodes"
BASE_KEY = "llf_timecode_base"
_LEAD = ("Timecode", "BlendShapeCount")


def sniff(header: str) -> bool:
    """Whether a header line is Live Link Face's (starts ``Timecode,BlendShapeCount``)."""
    fields = [f.strip().lower() for f in header.split(",")[:2]]
    return fields == [f.lower() for f in _LEAD]


def _row_rate(path: str | os.PathLike[str], codes: list[str], numbers: list[int]) -> tuple[float | None, int]:
    """(row rate, timecode base) from the timecodes; the rate is None for a single row."""
    try:
        parts = parse_timecodes(codes)
        base = infer_base_rate(parts)
        frames = timecodes_to_frames(parts, base)
    except TimecodeError as e:
        raise FormatError(path, str(e), line=numbers[e.row], column="Timecode") from None
    except ValueError as e:
        raise FormatError(path, str(e), column="Timecode") from None
    d = np.diff(frames)
    if (d <= 0).any():
        r = int(np.argmax(d <= 0)) + 1
        raise FormatError(path, f"timecode {codes[r]} is not after the row before ({codes[r - 1]}): "
                          "time must increase", line=numbers[r], column="Timecode")
    if len(codes) < 2:
        return None, base
    median = float(np.median(d))
    if np.all(np.abs(d - median) <= 0.0015):
        # Evenly spaced (to the .fff rounding): the whole span measures the rate precisely.
        span = float(frames[-1] - frames[0])
        return snap_rate(base * (len(codes) - 1) / span, decimal_tol=2e-3 / span + 1e-12), base
    # Dropped or doubled rows: the typical spacing is the rate.
    return snap_rate(base / median), base


def read(path: str | os.PathLike[str], fps: float | None = None) -> Clip:
    """Read a Live Link Face CSV; ``fps`` overrides the row rate inferred from timecodes."""
    text = read_text(path)
    header, header_line, lines, numbers = data_lines(text)
    if not sniff(header):
        raise FormatError(path, "not a Live Link Face CSV (the header must start Timecode,BlendShapeCount)",
                          line=header_line or 1)
    fields = split_header(header, ",")
    check_names(path, fields, header_line)
    names = fields[2:]
    if not names:
        raise FormatError(path, "no value columns after Timecode,BlendShapeCount", line=header_line)
    if not lines:
        raise FormatError(path, "no data rows after the header (zero frames)")
    codes = [line[: line.find(",")].strip() for line in lines]
    table = parse_numeric_rows(path, lines, numbers, ",", fields, skip=1)
    counts = table[:, 0]
    if (counts != np.floor(counts)).any() or (counts < 0).any():
        r = int(np.argmax((counts != np.floor(counts)) | (counts < 0)))
        raise FormatError(path, f"BlendShapeCount is not a whole number: {counts[r]:g}", line=numbers[r],
                          column="BlendShapeCount")
    values = table[:, 1:]
    rate, base = _row_rate(path, codes, numbers)
    if fps is None:
        fps = rate if rate is not None else float(base)
    extras = {TIMECODES_KEY: tuple(codes), BASE_KEY: base}
    return Clip(values, tuple(names), float(fps), codes[0], Path(path), extras)


def _layout(clip: Clip, path: Path) -> list[int | None]:
    """For each Live Link Face column, the clip column holding it (None: write zeros)."""
    match = rigs.get_rig("arkit").match(clip.names)
    if match.missing:
        shown = ", ".join(match.missing[:5]) + (" ..." if len(match.missing) > 5 else "")
        raise FactsError(f"{path}: cannot write Live Link Face: {len(match.missing)} ARKit shapes missing ({shown}); "
                         "convert with --to-rig arkit --fill-missing to fill them with neutral")
    if match.unknown:
        shown = ", ".join(match.unknown[:5]) + (" ..." if len(match.unknown) > 5 else "")
        raise FactsError(f"{path}: cannot write Live Link Face: columns that are not ARKit shapes or "
                         f"head/eye rotations: {shown}")
    by_canonical = {canon: clip.index(src) for canon, src in match.mapping.items()}
    rotations = {rigs.control_key(n): clip.index(n) for n in match.extra}
    llf_to_arkit = {src: canon for canon, src in rigs.get_rig("arkit").match(LIVE_LINK_FACE_ORDER).mapping.items()}
    cols: list[int | None] = [by_canonical[llf_to_arkit[n]] for n in LIVE_LINK_FACE_ORDER]
    cols += [rotations.get(rigs.control_key(r)) for r in LIVE_LINK_FACE_ROTATIONS]
    return cols


def write(clip: Clip, path: str | os.PathLike[str]) -> Path:
    """Write ``clip`` as a Live Link Face CSV that Epic's importers read."""
    path = Path(path)
    cols = _layout(clip, path)
    values = np.zeros((clip.n_frames, len(cols)), dtype=np.float32)
    for j, c in enumerate(cols):
        if c is not None:
            values[:, j] = clip.values[:, c]
    codes = clip.extras.get(TIMECODES_KEY)
    if codes is None or len(codes) != clip.n_frames:
        try:
            codes = format_timecodes(clip.n_frames, clip.fps, clip.start_timecode)
        except ValueError as e:
            raise FactsError(f"{path}: cannot make timecodes from the clip's start timecode: {e}") from None
    count = len(cols)
    prefix = [f"{tc},{count}" for tc in codes]
    header = ",".join(_LEAD + LIVE_LINK_FACE_ORDER + LIVE_LINK_FACE_ROTATIONS) + "\n"
    body = encode_rows(values, prefix)
    with atomic_file(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(header.encode("ascii"))
            f.write(body)
    return path
