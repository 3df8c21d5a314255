"""Versioned ``.npz`` files: the one place that writes and opens them.

Every ``.npz`` facts writes (clips ``facts.clip``, aligned takes ``facts.aligned``, time
warps ``facts.warp``) holds a ``schema`` and a ``version`` array beside its data.
:func:`write_versioned_npz` adds both and writes atomically; :func:`open_versioned_npz`
opens a file for reading after checking them, raising
:class:`~facts.toolkit.errors.FormatError` for a missing or unreadable file or another
schema (naming the schema found, with a hint for known ones) and
:class:`~facts.toolkit.errors.SchemaVersionError` for a version this build does not read.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .atomic import atomic_file
from .errors import FormatError, SchemaVersionError

_UNREADABLE = (OSError, ValueError, zipfile.BadZipFile, EOFError)


def write_versioned_npz(path: str | os.PathLike[str], schema: str, version: int, arrays: Mapping[str, np.ndarray]) -> Path:
    """Write ``arrays`` plus ``schema`` and ``version`` to ``path`` atomically (uncompressed)."""
    path = Path(path)
    with atomic_file(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, schema=np.array(schema), version=np.array(version), **arrays)
    return path


def schema_of(path: str | os.PathLike[str]) -> str | None:
    """The ``schema`` an ``.npz`` declares, or None (not an npz, or no schema)."""
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            return None
        with z:
            return str(z["schema"]) if "schema" in z.files else None
    except _UNREADABLE:
        return None


@contextmanager
def open_versioned_npz(
    path: str | os.PathLike[str],
    schema: str,
    known_versions: tuple[int, ...],
    what: str,
    hints: Mapping[str, str] | None = None,
) -> Iterator[np.lib.npyio.NpzFile]:
    """Open ``path`` as a ``schema`` file (``what`` names it in messages, e.g. "facts clip").

    ``hints`` maps other schemas to what to say instead, e.g. that an aligned take is not a
    clip. The yielded file is closed on exit.
    """
    try:
        with open(path, "rb") as f:
            magic = f.read(6)
        # np.load tries pickle on anything else and would blame pickling, not the file's kind.
        if not magic.startswith((b"PK", b"\x93NUMPY")):
            kind = "an empty file" if not magic else "not an .npz (zip) file"
            raise FormatError(path, f"{kind}, so not a {what} .npz")
        z = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise FormatError(path, "no such file") from None
    except IsADirectoryError:
        raise FormatError(path, f"a folder, not a {what} .npz") from None
    except _UNREADABLE as e:
        raise FormatError(path, f"not a readable .npz ({e})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise FormatError(path, f"a single .npy array, not a {what} .npz")
    with z:
        found = str(z["schema"]) if "schema" in z.files else None
        if found != schema:
            if hints and found in hints:
                raise FormatError(path, hints[found])
            detail = f"schema {found!r}, expected {schema!r}" if found else f"no {schema!r} schema marker"
            raise FormatError(path, f"not a {what} file ({detail})")
        version = int(z["version"]) if "version" in z.files else None
        if version not in known_versions:
            raise SchemaVersionError(path, schema, version, known_versions)
        yield z


def require(z: np.lib.npyio.NpzFile, path: str | os.PathLike[str], keys: tuple[str, ...], what: str) -> None:
    """Raise :class:`FormatError` naming the first of ``keys`` missing from ``z``."""
    for key in keys:
        if key not in z.files:
            raise FormatError(path, f"the {what} file has no {key!r} array")
