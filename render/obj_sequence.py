"""An animated mesh as a folder of Wavefront OBJs, one per frame, all with the same triangles.

:func:`write_obj_sequence` writes ``frame_000000.obj``, ``frame_000001.obj`` ... into a folder
that appears complete or not at all (:func:`facts.toolkit.atomic.atomic_dir`). Each file starts
with a comment naming the schema and version, the frame number and its time, so tools that
import OBJ sequences (Blender's Stop-motion-OBJ, Houdini, Maya) and people can both read it.
Raises :class:`~facts.toolkit.errors.FactsError` if the folder exists and ``overwrite`` is off.
"""

from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np

from facts.toolkit.atomic import atomic_dir
from facts.toolkit.progress import Progress

SCHEMA = "facts.obj-sequence"
SCHEMA_VERSION = 1


def frame_name(i: int) -> str:
    """File name of frame ``i``."""
    return f"frame_{i:06d}.obj"


def _vertex_block(v: np.ndarray) -> str:
    return "".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in v.tolist())


def write_obj_sequence(
    folder: str | PathLike[str], vertices: np.ndarray, faces: np.ndarray, fps: float, overwrite: bool = False
) -> list[Path]:
    """Write ``vertices`` [T, V, 3] as T OBJs sharing ``faces`` [F, 3]; return the files."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if vertices.ndim != 3 or vertices.shape[2] != 3 or vertices.shape[0] == 0:
        raise ValueError(f"vertices must be [frames, V, 3], got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be [F, 3], got {faces.shape}")
    n = vertices.shape[0]
    face_block = "".join(f"f {a} {b} {c}\n" for a, b, c in (faces + 1).tolist())
    folder = Path(folder)
    with atomic_dir(folder, overwrite=overwrite) as tmp, Progress(n, "obj frames", "frame") as bar:
        for i in range(n):
            head = f"# {SCHEMA} {SCHEMA_VERSION}\n# frame {i} of {n}, time {i / fps:.6f} s, {fps:g} fps\n"
            (tmp / frame_name(i)).write_text(head + _vertex_block(vertices[i]) + face_block, encoding="ascii")
            bar.update()
    return [folder / frame_name(i) for i in range(n)]
