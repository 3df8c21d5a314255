"""Content hashes: which exact files produced an output, and which takes hold the same values.

:func:`file_sha256` hashes a file's bytes; :func:`values_sha256` a take's values (shape and
float32 bytes, so the same take in two formats hashes alike); :class:`SameContent` finds
takes whose values are identical (one take filed twice, under two labels or in two splits).
Raises :class:`~facts.toolkit.errors.FactsError` (from :meth:`SameContent.add`) for copies of a
take on both sides of a split.
"""

from __future__ import annotations

import hashlib
import os

import numpy as np

from .errors import FactsError
from .input_files import open_input


def file_sha256(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes, read in chunks (bounded memory)."""
    h = hashlib.sha256()
    with open_input(path) as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def values_sha256(values: np.ndarray) -> str:
    """Hex SHA-256 of an array's shape and float32 values."""
    v = np.ascontiguousarray(values, np.float32)
    h = hashlib.sha256(repr(v.shape).encode("ascii"))
    h.update(v.tobytes())
    return h.hexdigest()


class SameContent:
    """Takes seen so far by the hash of their values; :meth:`add` says when one repeats another."""

    def __init__(self) -> None:
        self._seen: dict[str, tuple[str, str | None]] = {}

    def add(self, take: str, digest: str, split: str | None = None) -> str | None:
        """Record ``take`` (described as it should be named, e.g. with its file) with values
        hashing to ``digest``; a warning naming both takes when an earlier one has the same
        values, ``None`` otherwise. Copies in two different ``split``\\ s raise :class:`FactsError`."""
        first = self._seen.setdefault(digest, (take, split))
        if first == (take, split):
            return None
        other, other_split = first
        if split is not None and other_split is not None and split != other_split:
            raise FactsError(f"{take} has the same values as {other}, and they lie on both sides of a split "
                             f"({split} and {other_split}): the model would be scored on what it was trained on; "
                             "remove one copy, or give both the same split")
        return f"{take} has the same values as {other}: the same take filed twice?"
