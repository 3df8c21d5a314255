"""The toolkit's own clip file (``.npz``, schema ``facts.clip`` version 1).

Arrays: ``schema`` and ``version``; ``values`` float32 [frames, controls]; ``names``
(unicode); ``fps`` float64; ``start_timecode`` (empty string with ``has_start_timecode``
false when there is none); and, when the clip carries Live Link Face row timecodes,
``llf_timecodes`` and ``llf_timecode_base``, so a take converted through ``.npz`` keeps them;
when some frames were lost (tracking loss), ``lost_frames`` (bool) and ``lost_policy`` (how
their values were filled, :mod:`facts.toolkit.lost`).
Everything is stored exactly. Readers refuse other schema versions
(:class:`~facts.toolkit.errors.SchemaVersionError`) and other ``.npz`` files, naming the
aligned-take schema ``facts.aligned`` when that is what the file is.

Offers :func:`read` and :func:`write` (through :mod:`facts.toolkit.versioned_npz`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .clip import Clip
from .errors import FactsError, FormatError
from .format_livelinkface import BASE_KEY, TIMECODES_KEY
from .lost import LOST_KEY, POLICY_KEY
from .versioned_npz import open_versioned_npz, require, write_versioned_npz

NAME = "npz"
SCHEMA = "facts.clip"
VERSION = 1
KNOWN_VERSIONS = (1,)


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
    lost = clip.extras.get(LOST_KEY)
    if lost is not None and len(lost) == clip.n_frames:
        arrays[LOST_KEY] = np.asarray(lost, bool)
        arrays[POLICY_KEY] = np.array(str(clip.extras.get(POLICY_KEY)))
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
        if LOST_KEY in z.files:
            extras[LOST_KEY] = np.asarray(z[LOST_KEY], bool)
            extras[POLICY_KEY] = str(z[POLICY_KEY])
        rate = float(z["fps"]) if fps is None else float(fps)
    return Clip(values, names, rate, start, Path(path), extras)
