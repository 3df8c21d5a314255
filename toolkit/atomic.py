"""Atomic writes: a file or directory appears complete under its final name, or not at all.

:func:`atomic_file` and :func:`atomic_dir` yield a temporary path beside the destination; on
success it is renamed over the destination (``os.replace``), on any exception it is removed.
An interrupted run therefore never leaves something that looks valid.
"""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from .errors import FactsError


def _temp_beside(dest: Path) -> Path:
    return dest.with_name(f".{dest.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def _make_parent(dest: Path) -> None:
    """Create ``dest``'s folder, or a FactsError when a file or permissions stand in the way."""
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise FactsError(f"{dest}: cannot write here: a file stands where a folder of its path should be") from None
    except OSError as e:
        raise FactsError(f"{dest}: cannot create its folder ({e.strerror})") from None


@contextmanager
def atomic_file(dest: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path; rename it to ``dest`` when the block succeeds.

    The parent directory is created if needed; an existing folder at ``dest`` is an error. The
    temporary keeps ``dest``'s suffix so libraries that choose behaviour by extension
    (``np.save``, ``np.savez``) do not add one.
    """
    dest = Path(dest)
    if dest.is_dir():
        raise FactsError(f"{dest}: is a folder, not a file (name a file to write)")
    _make_parent(dest)
    tmp = _temp_beside(dest)
    tmp = tmp.with_name(tmp.name + dest.suffix)
    try:
        yield tmp
        if not tmp.exists():
            raise FactsError(f"{dest}: nothing was written")
        os.replace(tmp, dest)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextmanager
def atomic_dir(dest: str | os.PathLike[str], *, overwrite: bool = False) -> Iterator[Path]:
    """Yield a fresh temporary directory; rename it to ``dest`` when the block succeeds.

    An existing ``dest`` is an error unless ``overwrite``; then it is replaced only after the
    new directory is complete. An existing file at ``dest`` is always an error.
    """
    dest = Path(dest)
    if dest.exists() and not dest.is_dir():
        # Never let --force turn a mistyped output name into a deleted input file.
        raise FactsError(f"{dest}: is a file, not a folder (name a folder to write)")
    if dest.exists() and not overwrite:
        raise FactsError(f"{dest}: already exists (pass --force to replace it)")
    _make_parent(dest)
    tmp = _temp_beside(dest)
    tmp.mkdir()
    try:
        yield tmp
        if dest.exists():
            old = _temp_beside(dest)
            os.replace(dest, old)
            os.replace(tmp, dest)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, dest)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
