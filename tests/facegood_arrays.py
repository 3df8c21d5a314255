"""The bundled FACEGOOD take as FACEGOOD ships it: a weights .npy and a names .npy, saved by Python 2."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from facts.toolkit.formats import read_clip


def python2_npy(path: Path, array: np.ndarray) -> Path:
    """``array`` as a version 1.0 ``.npy`` whose header has Python 2's long integers (``116L``)."""
    shape = "(" + "".join(f"{n}L, " for n in array.shape).rstrip(" ") + ")" if array.ndim > 1 else \
        f"({array.shape[0]}L,)"
    header = f"{{'descr': '{array.dtype.str}', 'fortran_order': False, 'shape': {shape}, }}"
    header += " " * (63 - (10 + len(header)) % 64) + "\n"
    path.write_bytes(b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode("latin1")
                     + np.ascontiguousarray(array).tobytes())
    return path


def facegood_arrays(samples: Path, folder: Path, frames: int | None = None) -> tuple[Path, Path]:
    """(weights ``bs_value_1114_2_01.npy``, names ``bs_name.npy``) of the bundled FACEGOOD take."""
    clip = read_clip(samples / "facegood" / "facegood_1114_2_01.csv")
    folder.mkdir(parents=True, exist_ok=True)
    weights = python2_npy(folder / "bs_value_1114_2_01.npy", clip.values[:frames])
    names = python2_npy(folder / "bs_name.npy", np.array([n.encode("ascii") for n in clip.names]))
    return weights, names
