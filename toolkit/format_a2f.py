"""NVIDIA Audio2Face blendshape JSON: ``exportFps``, ``numPoses``, ``numFrames``,
``facsNames`` and ``weightMat`` (one row of ``numPoses`` weights per frame).

Other top-level keys Audio2Face writes (``trackPath``, and ``joints``/``rotations``/
``translations`` when it exports a skeleton) are kept in ``extras["a2f"]`` and written back.
Values are written as in :func:`facts.toolkit.format_csv.encode_rows` (ten decimals where
exact, else nine significant digits), so every float32 reads back unchanged.

Offers :func:`read`, :func:`write`, :func:`sniff`. Raises
:class:`~facts.toolkit.errors.FormatError` naming the file, the frame and the pose column.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .atomic import atomic_file
from .clip import Clip
from .errors import FormatError
from .format_csv import check_names, encode_rows, read_text
from .json_input import loads
from .limits import MAX_FPS

NAME = "a2f"
EXTRAS_KEY = "a2f"
_REQUIRED = ("exportFps", "numPoses", "numFrames", "facsNames", "weightMat")


def sniff(head: str) -> bool:
    """Whether the start of a file looks like an Audio2Face export (a JSON object with its keys)."""
    h = head.lstrip()
    return h.startswith("{") and ("weightMat" in h or "facsNames" in h or "exportFps" in h)


def _weights(path: str | os.PathLike[str], mat: object, names: tuple[str, ...]) -> np.ndarray:
    """``weightMat`` as float64 [frames, poses], naming the frame and pose of a bad entry."""
    if not isinstance(mat, list):
        raise FormatError(path, "weightMat must be a list of per-frame lists", column="weightMat")
    try:
        arr = np.array(mat)
        if arr.dtype.kind in "iuf" and arr.shape == (len(mat), len(names)):
            return arr.astype(np.float64)
    except ValueError:  # ragged: the loop below says where
        pass
    for f, row in enumerate(mat):
        if not isinstance(row, list) or len(row) != len(names):
            got = len(row) if isinstance(row, list) else type(row).__name__
            raise FormatError(path, f"ragged weightMat row: {got} weights for {len(names)} facsNames", frame=f,
                              column=names[len(row)] if isinstance(row, list) and len(row) < len(names) else None)
        for c, v in enumerate(row):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise FormatError(path, f"not a number: {v!r}", frame=f, column=names[c])
    return np.array(mat, dtype=np.float64).reshape(len(mat), len(names))  # e.g. zero frames


def read(path: str | os.PathLike[str], fps: float | None = None) -> Clip:
    """Read an Audio2Face blendshape JSON; ``fps`` overrides ``exportFps``."""
    doc = loads(read_text(path), path, "the file")
    if not isinstance(doc, dict):
        raise FormatError(path, "not an Audio2Face export (the JSON is not an object)")
    missing = [k for k in _REQUIRED if k not in doc]
    if missing:
        raise FormatError(path, f"not an Audio2Face blendshape export: no {', '.join(missing)}")
    names = doc["facsNames"]
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise FormatError(path, "facsNames must be a list of strings", column="facsNames")
    names = tuple(n.strip() for n in names)
    check_names(path, names, line=None)
    values = _weights(path, doc["weightMat"], names)
    if values.shape[0] == 0:
        raise FormatError(path, "weightMat has zero frames")
    bad = ~np.isfinite(values)
    if bad.any():
        f, c = (int(v) for v in np.argwhere(bad)[0])
        raise FormatError(path, "NaN or infinite weight", frame=f, column=names[c])
    for key, actual in (("numPoses", len(names)), ("numFrames", values.shape[0])):
        if doc[key] != actual:
            raise FormatError(path, f"{key} says {doc[key]!r} but the file holds {actual}", column=key)
    rate = doc["exportFps"] if fps is None else fps
    if isinstance(rate, bool) or not isinstance(rate, (int, float)):
        raise FormatError(path, f"exportFps must be a number, got {rate!r}", column="exportFps")
    if not 0 < rate <= MAX_FPS:
        raise FormatError(path, f"exportFps must be a frame rate above 0 and at most {MAX_FPS:g}, got {rate!r}",
                          column="exportFps")
    extras = {EXTRAS_KEY: {k: v for k, v in doc.items() if k not in _REQUIRED}}
    return Clip(values, names, float(rate), None, Path(path), extras)


def write(clip: Clip, path: str | os.PathLike[str]) -> Path:
    """Write ``clip`` as an Audio2Face blendshape JSON (atomically); return the path."""
    path = Path(path)
    other = dict(clip.extras.get(EXTRAS_KEY, {}))
    fps = int(clip.fps) if float(clip.fps).is_integer() else clip.fps
    head = {"exportFps": fps, "trackPath": other.pop("trackPath", ""), "numPoses": clip.n_controls,
            "numFrames": clip.n_frames, "facsNames": list(clip.names)}
    parts = [json.dumps(head, indent=4)[:-2], ',\n    "weightMat": [\n']
    rows = encode_rows(clip.values, sep=", ", row_start="        [", row_end="],\n")
    parts_bytes = [p.encode("utf-8") for p in parts] + [rows[:-2] + b"\n    ]"]
    for k, v in other.items():
        parts_bytes.append(f",\n    {json.dumps(k)}: {json.dumps(v)}".encode("utf-8"))
    parts_bytes.append(b"\n}\n")
    with atomic_file(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(b"".join(parts_bytes))
    return path
