"""Versioned ``.npz`` files: the one place that writes and opens them.

Every ``.npz`` facts writes (clips ``facts.clip``, aligned takes ``facts.aligned``, time
warps ``facts.warp``) holds a ``schema`` and a ``version`` array beside its data.
:func:`write_versioned_npz` adds both and writes atomically; :func:`open_versioned_npz`
opens a file for reading after checking them, raising
:class:`~facts.toolkit.errors.FormatError` for a missing or unreadable file or another
schema (naming the schema found, with a hint for known ones) and
:class:`~facts.toolkit.errors.SchemaVersionError` for a version this build does not read.

Before any array is loaded, :func:`check_members` reads every member's ``.npy`` header
(a few bytes, decompressing nothing else): a member holding Python objects (which only
pickle could load; facts never loads pickle) or declaring more bytes than the zip entry
holds or than :data:`facts.toolkit.limits.MAX_NPZ_BYTES` is refused, naming the member, so
loading never takes unbounded memory (an item of zero bytes, ``<U0``, counts as one byte:
a trillion of them would still be made one by one). :func:`check_npy_header` does the same
for a bare ``.npy`` file. Only regular files are opened (:mod:`facts.toolkit.input_files`).
A member of the wrong kind (a string where a number belongs) raises ``ValueError``/``TypeError`` in the reader, which
:func:`open_versioned_npz` turns into a :class:`FormatError` naming the member read last.

:func:`load_npy` opens a bare ``.npy`` the same way (no pickle). Arrays saved by Python 2
(FACEGOOD's, for one) make NumPy warn about their header on every load; facts reads them
without passing that warning on (:func:`python2_headers_quietly`), since nothing is wrong with
the data.
"""

from __future__ import annotations

import os
import warnings
import zipfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from . import limits
from .atomic import atomic_file
from .errors import FormatError, SchemaVersionError
from .input_files import check_input, open_input

_UNREADABLE = (OSError, ValueError, zipfile.BadZipFile, EOFError)
# What a reader raises on a member of the wrong kind: float("abc"), int(array of 3), ...
_MALFORMED = (ValueError, TypeError, IndexError, KeyError, OverflowError)


@contextmanager
def python2_headers_quietly() -> Iterator[None]:
    """Inside the block, NumPy does not warn that an array's header was written by Python 2."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*created on Python 2", category=UserWarning)
        yield


def load_npy(path: str | os.PathLike[str]) -> np.ndarray:
    """A bare ``.npy`` array (never pickle), its header checked first (:func:`check_npy_header`);
    :class:`FormatError` for one that does not load."""
    check_npy_header(path)
    try:
        with python2_headers_quietly():
            return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise FormatError(path, f"not a readable .npy array ({e})") from None


def write_versioned_npz(
    path: str | os.PathLike[str], schema: str, version: int, arrays: Mapping[str, np.ndarray]
) -> Path:
    """Write ``arrays`` plus ``schema`` and ``version`` to ``path`` atomically (uncompressed)."""
    path = Path(path)
    with atomic_file(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, schema=np.array(schema), version=np.array(version), **arrays)
    return path


def _declared_bytes(path: str | os.PathLike[str], f, what: str, available: int) -> int:
    """The bytes the ``.npy`` header at ``f`` declares, refusing objects and more than ``available``."""
    try:
        version = np.lib.format.read_magic(f)
        reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        with python2_headers_quietly():
            shape, _, dtype = reader(f)
    except (ValueError, EOFError, SyntaxError) as e:
        raise FormatError(path, f"{what} is not a readable array ({e})") from None
    if dtype.hasobject:
        raise FormatError(path, f"{what} holds Python objects, which only pickle could load (facts never loads "
                          "pickle)")
    nbytes = int(np.prod(shape, dtype=object)) * max(dtype.itemsize, 1)
    if nbytes > available:
        raise FormatError(path, f"{what} declares shape {list(shape)} of {dtype} ({nbytes} bytes) but holds "
                          f"only {available} bytes")
    return nbytes


def check_npy_header(path: str | os.PathLike[str], max_bytes: int | None = None) -> None:
    """Refuse a ``.npy`` file whose header declares objects or more data than it holds or than
    ``max_bytes`` (default :data:`~facts.toolkit.limits.MAX_NPZ_BYTES`)."""
    limit = limits.MAX_NPZ_BYTES if max_bytes is None else max_bytes
    with open_input(path) as f:
        size = os.fstat(f.fileno()).st_size
        nbytes = _declared_bytes(path, f, "the array", size)
    if nbytes > limit:
        raise FormatError(path, f"the array declares {nbytes} bytes, over the {limit}-byte limit (a damaged or "
                          "hostile file?)")


def check_members(path: str | os.PathLike[str], max_bytes: int | None = None) -> None:
    """Refuse an ``.npz`` whose members hold objects or declare too much data (see module doc)."""
    limit = limits.MAX_NPZ_BYTES if max_bytes is None else max_bytes
    total = 0
    check_input(path)
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                member = info.filename.removesuffix(".npy")
                if info.file_size > limit:
                    raise FormatError(path, f"member {member!r} declares {info.file_size} bytes, over the "
                                      f"{limit}-byte limit for one .npz (a damaged or hostile file?)")
                with zf.open(info) as f:
                    nbytes = _declared_bytes(path, f, f"member {member!r}", info.file_size)
                total += nbytes
                if total > limit:
                    raise FormatError(path, f"the arrays declare over {limit} bytes in all, the limit for one "
                                      ".npz (a damaged or hostile file?)")
    except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, RuntimeError, EOFError) as e:
        raise FormatError(path, f"not a readable .npz ({e})") from None


def schema_of(path: str | os.PathLike[str]) -> str | None:
    """The ``schema`` an ``.npz`` declares, or None (not an npz, no schema, or a refused one)."""
    try:
        check_members(path)
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            return None
        with z, python2_headers_quietly():
            return str(z["schema"]) if "schema" in z.files else None
    except (*_UNREADABLE, FormatError):
        return None


class _Members:
    """An open ``NpzFile`` that remembers which member was read last (for messages)."""

    def __init__(self, z: np.lib.npyio.NpzFile) -> None:
        self._z = z
        self.files = z.files
        self.last: str | None = None

    def __getitem__(self, key: str) -> np.ndarray:
        self.last = key
        with python2_headers_quietly():
            return self._z[key]

    def __contains__(self, key: str) -> bool:
        return key in self._z

    def get(self, key: str, default=None):
        return self[key] if key in self.files else default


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
        with open_input(path) as f:
            magic = f.read(6)
        # np.load tries pickle on anything else and would blame pickling, not the file's kind.
        if not magic.startswith((b"PK", b"\x93NUMPY")):
            kind = "an empty file" if not magic else "not an .npz (zip) file"
            raise FormatError(path, f"{kind}, so not a {what} .npz")
        if not magic.startswith(b"PK"):
            raise FormatError(path, f"a single .npy array, not a {what} .npz")
        check_members(path)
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
        members = _Members(z)
        try:
            found = str(members["schema"]) if "schema" in z.files else None
            if found != schema:
                if hints and found in hints:
                    raise FormatError(path, hints[found])
                detail = f"schema {found!r}, expected {schema!r}" if found else f"no {schema!r} schema marker"
                raise FormatError(path, f"not a {what} file ({detail})")
            version = int(members["version"]) if "version" in z.files else None
        except _MALFORMED as e:
            raise FormatError(path, f"malformed schema or version member ({e})") from None
        if version not in known_versions:
            raise SchemaVersionError(path, schema, version, known_versions)
        try:
            yield members
        except _MALFORMED as e:
            where = f"member {members.last!r}" if members.last else "a member"
            raise FormatError(path, f"{where} is malformed ({type(e).__name__}: {e})") from None


def require(z: np.lib.npyio.NpzFile, path: str | os.PathLike[str], keys: tuple[str, ...], what: str) -> None:
    """Raise :class:`FormatError` naming the first of ``keys`` missing from ``z``."""
    for key in keys:
        if key not in z.files:
            raise FormatError(path, f"the {what} file has no {key!r} array")
