"""The toolkit's own clip file (``.npz``, schema ``facts.clip`` version 1).

Arrays: ``schema`` and ``version``; ``values`` float32 [frames, controls]; ``names``
(unicode); ``fps`` float64; ``start_timecode`` (empty string with ``has_start_timecode``
false when there is none); and, when the clip carries Live Link Face row timecodes,
``llf_timecodes``, ``llf_timecode_base`` and the header's spelling of the count column
``llf_count_column`` (``BlendShapeCount`` or ``BlendshapeCount``), so a take converted through
``.npz`` keeps them, and its row times and timing are worked out again on reading; a CSV time
column's row times as ``row_times`` and its first time as ``csv_time_offset``; when some frames
were lost (tracking loss), ``lost_frames`` (bool) and ``lost_policy`` (how their values were
filled, :mod:`facts.toolkit.lost`); and for a clip read from a Live Link Face or generic CSV,
the text read (``source_*``, :class:`~facts.toolkit.source_text.SourceText`), so converting
that ``.npz`` back to CSV gives the very bytes read, however the file spelled or formatted
them. Everything is stored exactly. Readers refuse other schema versions
(:class:`~facts.toolkit.errors.SchemaVersionError`) and other ``.npz`` files, naming the
aligned-take schema ``facts.aligned`` when that is what the file is.

Offers :func:`read` and :func:`write` (through :mod:`facts.toolkit.versioned_npz`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .clip import ROW_TIMES_KEY, Clip
from .errors import FactsError, FormatError
from .format_livelinkface import BASE_KEY, COUNT_KEY, TIMECODES_KEY, timecode_extras
from .lost import LOST_KEY, POLICY_KEY
from .source_text import SOURCE_KEY, SourceText
from .versioned_npz import open_versioned_npz, require, write_versioned_npz

NAME = "npz"
SCHEMA = "facts.clip"
VERSION = 1
KNOWN_VERSIONS = (1,)
_CSV_OFFSET = "csv_time_offset"
# SourceText fields stored as "source_<field>" (the text as UTF-8 bytes: str arrays cannot hold NUL).
_SOURCE_ARRAYS = ("rows", "columns", "names", "values", "lost")


def _source_arrays(source: SourceText) -> dict[str, np.ndarray]:
    arrays = {f"source_{k}": np.asarray(getattr(source, k)) for k in _SOURCE_ARRAYS}
    arrays["source_names"] = np.array(source.names, dtype=np.str_)
    arrays.update(source_format=np.array(source.format), source_bom=np.array(source.bom),
                  source_delimiter=np.array(source.delimiter),
                  source_text=np.frombuffer(source.text.encode("utf-8"), np.uint8))
    return arrays


def _read_source(z) -> SourceText | None:
    if "source_text" not in z.files:
        return None
    text = np.asarray(z["source_text"], np.uint8).tobytes().decode("utf-8")
    return SourceText(str(z["source_format"]), text, bool(z["source_bom"]), np.asarray(z["source_rows"], np.int64),
                      str(z["source_delimiter"]), tuple(int(c) for c in z["source_columns"]),
                      tuple(str(n) for n in z["source_names"]), np.asarray(z["source_values"], np.float32),
                      np.asarray(z["source_lost"], bool))


def write(clip: Clip, path: str | os.PathLike[str]) -> Path:
    """Write ``clip`` as a ``facts.clip`` ``.npz`` (atomically); return the path."""
    path = Path(path)
    if any("\x00" in n for n in clip.names) or "\x00" in (clip.start_timecode or ""):
        raise FactsError(f"{path}: a control name or the start timecode holds a NUL character, "
                         "which .npz text arrays cannot keep")
    arrays = {
        "values": clip.values,
        "names": np.array(clip.names, dtype=np.str_),
        "fps": np.array(clip.fps, dtype=np.float64),
        "start_timecode": np.array(clip.start_timecode or ""),
        "has_start_timecode": np.array(clip.start_timecode is not None),
    }
    codes = clip.extras.get(TIMECODES_KEY)
    if codes is not None and len(codes) == clip.n_frames:
        arrays[TIMECODES_KEY] = np.array(codes, dtype=np.str_)
        arrays[BASE_KEY] = np.array(int(clip.extras.get(BASE_KEY, 60)))
        if COUNT_KEY in clip.extras:
            arrays[COUNT_KEY] = np.array(str(clip.extras[COUNT_KEY]))
    elif ROW_TIMES_KEY in clip.extras and len(clip.extras[ROW_TIMES_KEY]) == clip.n_frames:
        arrays[ROW_TIMES_KEY] = np.asarray(clip.extras[ROW_TIMES_KEY], np.float64)
    if _CSV_OFFSET in clip.extras:
        arrays[_CSV_OFFSET] = np.array(float(clip.extras[_CSV_OFFSET]))
    lost = clip.extras.get(LOST_KEY)
    if lost is not None and len(lost) == clip.n_frames:
        arrays[LOST_KEY] = np.asarray(lost, bool)
        arrays[POLICY_KEY] = np.array(str(clip.extras.get(POLICY_KEY)))
    source = clip.extras.get(SOURCE_KEY)
    if isinstance(source, SourceText):
        arrays.update(_source_arrays(source))
    return write_versioned_npz(path, SCHEMA, VERSION, arrays)


def read(path: str | os.PathLike[str], fps: float | None = None) -> Clip:
    """Read a ``facts.clip`` ``.npz``; ``fps`` overrides the stored rate."""
    hint = {"facts.aligned": "a facts aligned take (phoneme/viseme probabilities), not an animation clip"}
    with open_versioned_npz(path, SCHEMA, KNOWN_VERSIONS, "facts clip", hint) as z:
        require(z, path, ("values", "names", "fps"), SCHEMA)
        values = z["values"]
        if values.dtype != np.float32:
            raise FormatError(path, f"values must be float32, found {values.dtype}")
        names = tuple(str(n) for n in z["names"])
        start = str(z["start_timecode"]) if bool(z.get("has_start_timecode", False)) else None
        extras: dict = {}
        if TIMECODES_KEY in z.files:
            extras[TIMECODES_KEY] = tuple(str(c) for c in z[TIMECODES_KEY])
            extras[BASE_KEY] = int(z[BASE_KEY])
            if COUNT_KEY in z.files:
                extras[COUNT_KEY] = str(z[COUNT_KEY])
            if len(extras[TIMECODES_KEY]) == len(values):
                extras.update(timecode_extras(extras[TIMECODES_KEY], extras[BASE_KEY]))
        elif ROW_TIMES_KEY in z.files and len(z[ROW_TIMES_KEY]) == len(values):
            extras[ROW_TIMES_KEY] = np.asarray(z[ROW_TIMES_KEY], np.float64)
        if _CSV_OFFSET in z.files:
            extras[_CSV_OFFSET] = float(z[_CSV_OFFSET])
        if LOST_KEY in z.files:
            extras[LOST_KEY] = np.asarray(z[LOST_KEY], bool)
            extras[POLICY_KEY] = str(z[POLICY_KEY])
        source = _read_source(z)
        rate = float(z["fps"]) if fps is None else float(fps)
    clip = Clip(values, names, rate, start, Path(path), extras)
    if source is not None:
        clip.extras[SOURCE_KEY] = source
    return clip
