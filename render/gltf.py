"""Binary glTF 2.0 (GLB) export of a blendshape animation, and a GLB reader to check it.

:func:`encode_glb` / :func:`write_glb` store one node with one triangle mesh: the neutral
``POSITION`` s, the triangles, one morph target per blendshape (``POSITION`` deltas, named in
``mesh.extras.targetNames``, the convention Blender and three.js read) and one animation whose
channel drives the node's ``weights`` with ``LINEAR`` interpolation, keyed at each frame's time
(``i / fps``). ``asset.extras`` carries the schema name and version.

:func:`read_glb` splits a GLB into its JSON and binary chunks and :func:`accessor_array`
decodes one accessor, enough to verify what was written. They raise
:class:`~facts.toolkit.errors.FormatError` for a file that is not GLB 2.0 and
:class:`~facts.toolkit.errors.SchemaVersionError` for a facts GLB of an unknown version.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FormatError, SchemaVersionError
from facts.toolkit.json_input import Obj, loads

SCHEMA = "facts.mesh-animation"
SCHEMA_VERSION = 1
_KNOWN_VERSIONS = (1,)

_FLOAT, _UINT16, _UINT32 = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_COMPONENTS = {"SCALAR": 1, "VEC3": 3}
_DTYPES = {_FLOAT: np.float32, _UINT16: np.uint16, _UINT32: np.uint32}


class _Buffer:
    """Accumulates 4-byte-aligned buffer views and their accessors."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.size = 0
        self.views: list[dict[str, Any]] = []
        self.accessors: list[dict[str, Any]] = []

    def add(self, array: np.ndarray, kind: str, target: int | None = None, bounds: bool = False) -> int:
        data = np.ascontiguousarray(array)
        component = {np.dtype(np.float32): _FLOAT, np.dtype(np.uint16): _UINT16, np.dtype(np.uint32): _UINT32}[
            data.dtype
        ]
        raw = data.tobytes()
        view: dict[str, Any] = {"buffer": 0, "byteOffset": self.size, "byteLength": len(raw)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        pad = (-len(raw)) % 4
        self.parts.append(raw + b"\x00" * pad)
        self.size += len(raw) + pad
        count = data.shape[0] if kind != "SCALAR" else data.size
        accessor: dict[str, Any] = {
            "bufferView": len(self.views) - 1,
            "componentType": component,
            "count": int(count),
            "type": kind,
        }
        if bounds:
            flat = data.reshape(int(count), _COMPONENTS[kind])
            accessor["min"] = [float(v) for v in flat.min(axis=0)]
            accessor["max"] = [float(v) for v in flat.max(axis=0)]
        self.accessors.append(accessor)
        return len(self.accessors) - 1

    def bytes(self) -> bytes:
        return b"".join(self.parts)


def encode_glb(
    neutral: np.ndarray,
    faces: np.ndarray,
    deltas: np.ndarray,
    target_names: tuple[str, ...] | list[str],
    weights: np.ndarray,
    fps: float,
    name: str = "face",
) -> bytes:
    """GLB bytes: ``neutral`` [V,3], ``faces`` [F,3], ``deltas`` [K,V,3], ``weights`` [frames, K] at ``fps``."""
    neutral = np.asarray(neutral, dtype=np.float32)
    deltas = np.asarray(deltas, dtype=np.float32)
    weights = np.asarray(weights, dtype=np.float32)
    faces = np.asarray(faces)
    k = len(target_names)
    if deltas.shape != (k, *neutral.shape) or weights.ndim != 2 or weights.shape[1] != k or weights.shape[0] == 0:
        raise ValueError(
            f"shapes disagree: neutral {neutral.shape}, deltas {deltas.shape}, weights {weights.shape}, {k} names"
        )
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps!r}")
    buf = _Buffer()
    position = buf.add(neutral, "VEC3", _ARRAY_BUFFER, bounds=True)
    index_type = np.uint16 if neutral.shape[0] <= 65535 else np.uint32
    indices = buf.add(faces.astype(index_type).reshape(-1), "SCALAR", _ELEMENT_ARRAY_BUFFER)
    targets = [{"POSITION": buf.add(deltas[i], "VEC3", _ARRAY_BUFFER, bounds=True)} for i in range(k)]
    times = buf.add((np.arange(weights.shape[0], dtype=np.float64) / fps).astype(np.float32), "SCALAR", bounds=True)
    values = buf.add(weights.reshape(-1), "SCALAR")
    binary = buf.bytes()
    doc = {
        "asset": {
            "version": "2.0",
            "generator": "facts export-mesh",
            "extras": {"schema": SCHEMA, "version": SCHEMA_VERSION},
        },
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": name, "mesh": 0}],
        "meshes": [
            {
                "name": name,
                "primitives": [
                    {"attributes": {"POSITION": position}, "indices": indices, "mode": 4, "targets": targets}
                ],
                "weights": [0.0] * k,
                "extras": {"targetNames": list(target_names)},
            }
        ],
        "animations": [
            {
                "name": "take",
                "samplers": [{"input": times, "output": values, "interpolation": "LINEAR"}],
                "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
            }
        ],
        "buffers": [{"byteLength": len(binary)}],
        "bufferViews": buf.views,
        "accessors": buf.accessors,
    }
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    text += b" " * ((-len(text)) % 4)
    total = 12 + 8 + len(text) + 8 + len(binary)
    return b"".join(
        [
            struct.pack("<4sII", b"glTF", 2, total),
            struct.pack("<I4s", len(text), b"JSON"),
            text,
            struct.pack("<I4s", len(binary), b"BIN\x00"),
            binary,
        ]
    )


def write_glb(
    path: str | PathLike[str],
    neutral: np.ndarray,
    faces: np.ndarray,
    deltas: np.ndarray,
    target_names: tuple[str, ...] | list[str],
    weights: np.ndarray,
    fps: float,
    name: str = "face",
) -> Path:
    """Write :func:`encode_glb`'s bytes to ``path`` atomically; return the path."""
    data = encode_glb(neutral, faces, deltas, target_names, weights, fps, name)
    with atomic_file(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


@dataclass(frozen=True)
class Glb:
    """A parsed GLB: the JSON document and the binary chunk."""

    doc: dict[str, Any]
    binary: bytes


def read_glb(path: str | PathLike[str]) -> Glb:
    """Parse a GLB 2.0 file into its JSON and BIN chunks."""
    data = Path(path).read_bytes()
    if len(data) < 20 or data[:4] != b"glTF":
        raise FormatError(path, "not a GLB file (no 'glTF' magic)")
    _, version, total = struct.unpack_from("<4sII", data, 0)
    if version != 2:
        raise FormatError(path, f"GLB container version {version}; only 2 is read")
    if total != len(data):
        raise FormatError(path, f"header says {total} bytes but the file has {len(data)}")
    chunks: dict[bytes, bytes] = {}
    at = 12
    while at < len(data):
        if at + 8 > len(data):
            raise FormatError(path, f"truncated chunk header at byte {at}")
        length, kind = struct.unpack_from("<I4s", data, at)
        if at + 8 + length > len(data):
            raise FormatError(path, f"chunk {kind!r} at byte {at} runs past the end")
        chunks.setdefault(kind, data[at + 8 : at + 8 + length])
        at += 8 + length
    if b"JSON" not in chunks:
        raise FormatError(path, "no JSON chunk")
    doc = loads(chunks[b"JSON"], path, "the JSON chunk", Obj())
    extras = doc.get("asset", {}).get("extras", {})
    if isinstance(extras, dict) and extras.get("schema") == SCHEMA and extras.get("version") not in _KNOWN_VERSIONS:
        raise SchemaVersionError(path, SCHEMA, extras.get("version"), _KNOWN_VERSIONS)
    return Glb(doc, chunks.get(b"BIN\x00", b""))


def accessor_array(glb: Glb, index: int) -> np.ndarray:
    """Decode accessor ``index`` (tightly packed, non-sparse) to [count] or [count, components]."""
    acc = glb.doc["accessors"][index]
    view = glb.doc["bufferViews"][acc["bufferView"]]
    dtype = np.dtype(_DTYPES[acc["componentType"]])
    comps = _COMPONENTS[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    arr = np.frombuffer(glb.binary, dtype=dtype, count=acc["count"] * comps, offset=start)
    return arr if comps == 1 else arr.reshape(acc["count"], comps)
