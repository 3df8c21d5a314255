"""Epic Live Link Face CSV: ``Timecode``, ``BlendShapeCount``, 52 ARKit shapes, 9 rotations.

Each row is stamped ``HH:MM:SS:FF.fff`` on a 60 fps timecode base (see
:mod:`facts.toolkit.timecode`). The row rate comes from the timecodes' spacing (over the
whole take when rows are evenly spaced, the median spacing when some were dropped), snapped
to a standard rate: Epic's 30 Hz takes advance about two base frames a row. A single row
reads at the base rate unless ``fps`` is given; rows that all carry the same timecode give
no rate at all and are refused unless ``fps`` is given (then they are read as evenly
spaced). Both header spellings exist in the wild (``BlendShapeCount``, ``BlendshapeCount``)
and both read. The clip keeps the file's own column
names and order, its first timecode as ``start_timecode``, every row's timecode in
``extras["llf_timecodes"]``, each row's real time (``row_times``), the take's
:class:`~facts.toolkit.timecode.FrameTiming` (nominal and measured rate, dropped, repeated
and jumped frames) and the source text, so writing what was read gives the same bytes back.

A row of only the timecode and ``0`` is a frame where the phone lost the face: it is marked
lost and filled by the ``lost`` policy (:mod:`facts.toolkit.lost`).

Writing a clip read from such a file with the same columns changes only the cells of
controls whose values changed; lost rows, timecodes, header spelling, formatting and line
endings stay the bytes read. Any other clip whose controls are the ARKit-52 shapes under any
common spelling (``mouthSmileLeft``, ``MouthSmileLeft``, ``mouthSmile_L``), optionally with
the rotation columns (written as 0 when absent), is written in Epic's header and column
order with the kept timecodes or new ones from the clip's rate and start timecode, and
values with ten decimals where exact (see :func:`facts.toolkit.number_text.encode_rows`).

Offers :func:`read`, :func:`write`, :func:`sniff` and :func:`timecode_extras` (the row times
and timing of kept timecodes, for readers of other files that carry them). Raises
:class:`~facts.toolkit.errors.FormatError` naming file, line and column.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from . import rigs
from .arkit import LIVE_LINK_FACE_ORDER, LIVE_LINK_FACE_ROTATIONS
from .clip import ROW_TIMES_KEY, Clip
from .errors import FactsError, FormatError
from .format_csv import check_line_ends, check_names, data_lines, parse_rows_with_lost, read_text_bom, split_header
from .lost import DEFAULT_POLICY, LOST_KEY, POLICY_KEY, check_policy, fill_lost, lost_mask
from .number_text import encode_rows
from .source_text import SOURCE_KEY, SourceText, write_text_clip
from .timecode import (
    FrameTiming,
    TimecodeError,
    format_timecodes,
    frame_timing,
    infer_base_rate,
    parse_timecodes,
    snap_rate,
    timecodes_to_frames,
)

NAME = "livelinkface"
TIMECODES_KEY = "llf_timecodes"
BASE_KEY = "llf_timecode_base"
COUNT_KEY = "llf_count_column"  # the header's spelling: BlendShapeCount or BlendshapeCount
TIMING_KEY = "frame_timing"
_LEAD = ("Timecode", "BlendShapeCount")


def sniff(header: str) -> bool:
    """Whether a header line is Live Link Face's (starts ``Timecode,BlendShapeCount``)."""
    fields = [f.strip().lower() for f in header.split(",")[:2]]
    return fields == [f.lower() for f in _LEAD]


def _row_timing(path: str | os.PathLike[str], codes: list[str], numbers: list[int]) -> tuple[float | None, np.ndarray,
                                                                                          FrameTiming]:
    """(row rate, row positions in base frames, timing) from the timecodes; the rate is None for one row."""
    try:
        parts = parse_timecodes(codes)
        base = infer_base_rate(parts)
        frames = timecodes_to_frames(parts, base)
    except TimecodeError as e:
        raise FormatError(path, str(e), line=numbers[e.row], column="Timecode") from None
    except ValueError as e:
        raise FormatError(path, str(e), column="Timecode") from None
    d = np.diff(frames)
    if (d < 0).any():
        r = int(np.argmax(d < 0)) + 1
        raise FormatError(path, f"timecode {codes[r]} is before the row before ({codes[r - 1]}): "
                          "time must not go back", line=numbers[r], frame=r, column="Timecode")
    timing = frame_timing(frames, base)
    if len(codes) < 2 or timing.measured_rate is None:
        return None, frames, timing
    median = float(np.median(d))
    if np.all(np.abs(d - median) <= 0.0015):
        # Evenly spaced (to the .fff rounding): the whole span measures the rate precisely.
        span = float(frames[-1] - frames[0])
        return snap_rate(base * (len(codes) - 1) / span, decimal_tol=2e-3 / span + 1e-12), frames, timing
    # Dropped or doubled rows: the typical spacing is the rate.
    return snap_rate(base / timing.step), frames, timing


def timecode_extras(codes: tuple[str, ...], base: int) -> dict:
    """``row_times`` and ``frame_timing`` extras of rows stamped ``codes`` on a ``base`` timecode
    (empty when they do not parse: the rows then count as evenly spaced)."""
    try:
        frames = timecodes_to_frames(parse_timecodes(codes), base)
    except ValueError:
        return {}
    if len(frames) == 0 or (np.diff(frames) < 0).any():
        return {}
    return {ROW_TIMES_KEY: (frames - frames[0]) / base, TIMING_KEY: frame_timing(frames, base)}


def read(path: str | os.PathLike[str], fps: float | None = None, lost: str = DEFAULT_POLICY) -> Clip:
    """Read a Live Link Face CSV; ``fps`` overrides the row rate inferred from timecodes;
    ``lost`` fills rows of only a timecode and count (see :mod:`facts.toolkit.lost`)."""
    check_policy(lost)
    text, bom = read_text_bom(path)
    check_line_ends(path, text)
    header, header_line, lines, numbers = data_lines(text)
    if not sniff(header):
        raise FormatError(path, "not a Live Link Face CSV (the header must start Timecode,BlendShapeCount)",
                          line=header_line or 1)
    fields = split_header(header, ",", path, header_line)
    check_names(path, fields, header_line)
    names = fields[2:]
    if not names:
        raise FormatError(path, "no value columns after Timecode,BlendShapeCount", line=header_line)
    if not lines:
        raise FormatError(path, "no data rows after the header (zero frames)")
    codes = [line[: line.find(",")].strip() if "," in line else line.strip() for line in lines]
    table, lost_rows = parse_rows_with_lost(path, lines, numbers, ",", fields, keep=(0, 1), skip=1)
    counts = table[:, 0]
    wrong = (counts != np.floor(counts)) | (counts < 0)
    if wrong.any():
        r = int(np.argmax(wrong))
        raise FormatError(path, f"{fields[1]} is not a whole number: {counts[r]:g}", line=numbers[r], frame=r,
                          column=fields[1])
    values = table[:, 1:]
    rate, frames, timing = _row_timing(path, codes, numbers)
    frozen = len(codes) > 1 and rate is None  # every row has the same timecode
    if frozen and fps is None:
        raise FormatError(path, f"every row has the timecode {codes[0]}, so the rows give no frame rate: pass the "
                          "rate (facts convert --in-fps N, facts info --fps N)", line=numbers[1], column="Timecode")
    if fps is None:
        fps = rate if rate is not None else float(timing.base)
    times = np.arange(len(codes)) / float(fps) if frozen else (frames - frames[0]) / timing.base
    extras = {TIMECODES_KEY: tuple(codes), BASE_KEY: timing.base, COUNT_KEY: fields[1], TIMING_KEY: timing,
              ROW_TIMES_KEY: times}
    if lost_rows.any():
        values = fill_lost(values, lost_rows, lost, path, numbers)
        extras[LOST_KEY] = lost_rows
        extras[POLICY_KEY] = lost
    clip = Clip(values, tuple(names), float(fps), codes[0], Path(path), extras)
    clip.extras[SOURCE_KEY] = SourceText(NAME, text, bom, np.asarray(numbers, np.int64) - 1,
                                         ",", tuple(range(2, len(fields))), clip.names, clip.values.copy(), lost_rows)
    return clip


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
    """Write ``clip`` as a Live Link Face CSV that Epic's importers read.

    A clip read from a Live Link Face file with the same columns and frames is written back
    as that file with only the changed cells re-encoded (:mod:`facts.toolkit.source_text`);
    any other in Epic's layout, lost frames as rows of only the timecode and ``0``.
    """
    return write_text_clip(clip, Path(path), NAME, _layout_bytes)


def _layout_bytes(clip: Clip, path: Path) -> bytes:
    """The clip in Epic's header and column order (the source's count-column spelling kept)."""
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
    lead = (_LEAD[0], str(clip.extras.get(COUNT_KEY, _LEAD[1])))
    header = ",".join(lead + LIVE_LINK_FACE_ORDER + LIVE_LINK_FACE_ROTATIONS) + "\n"
    body = encode_rows(values, prefix)
    lost = lost_mask(clip.extras, clip.n_frames)
    if lost.any():
        rows = body.split(b"\n")
        for i in np.flatnonzero(lost).tolist():
            rows[i] = f"{codes[i]},0".encode("ascii")
        body = b"\n".join(rows)
    return header.encode("ascii") + body
