"""Opening the files facts reads: regular files only, never more bytes than a bound allows.

A FIFO (named pipe) given as an input would block a reader forever, a character device
(``/dev/zero``) would feed it without end, and a 2 GB sparse file would be read whole to
look at its first line. Every reader opens its input through :func:`open_input` (or
:func:`read_input`, :func:`read_head`): the path is opened without blocking, then checked to
be a regular file (a folder, FIFO, device or socket is refused, naming what it is) and, when
a bound is given, to hold no more than that many bytes. :func:`check_input` checks a path
the same way for readers that open it themselves (NumPy, zipfile, onnxruntime);
:func:`file_kind` names what a path is.

Raises :class:`~facts.toolkit.errors.FormatError` naming the file and what is wrong.
"""

from __future__ import annotations

import fcntl
import os
import stat
from typing import BinaryIO

from .errors import FormatError

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def kind_of_mode(mode: int) -> str:
    """``"a regular file"``, ``"a folder"``, ``"a FIFO (named pipe)"``, ... for a ``st_mode``."""
    for test, name in _KINDS:
        if test(mode):
            return name
    return "a regular file" if stat.S_ISREG(mode) else "not a regular file"


def file_kind(path: str | os.PathLike[str]) -> str | None:
    """What ``path`` is (see :func:`kind_of_mode`), following links; None when it does not exist."""
    try:
        return kind_of_mode(os.stat(path).st_mode)
    except (FileNotFoundError, NotADirectoryError):
        return None


def _size(n: int) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} bytes"


def _check_stat(path: str | os.PathLike[str], st: os.stat_result, what: str, max_bytes: int | None) -> None:
    if not stat.S_ISREG(st.st_mode):
        raise FormatError(path, f"is {kind_of_mode(st.st_mode)}, not a {what} (facts reads regular files only)")
    if max_bytes is not None and st.st_size > max_bytes:
        raise FormatError(path, f"holds {_size(st.st_size)}, more than the {_size(max_bytes)} facts reads from one "
                          f"{what} (a damaged file?)")


def _os_error(path: str | os.PathLike[str], e: OSError, what: str) -> FormatError:
    if isinstance(e, (FileNotFoundError, NotADirectoryError)):
        return FormatError(path, f"no such {what}")
    return FormatError(path, f"cannot read it ({e.strerror or e})")


def check_input(path: str | os.PathLike[str], what: str = "file", max_bytes: int | None = None) -> None:
    """Refuse ``path`` unless it is an existing regular file of at most ``max_bytes`` bytes."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise _os_error(path, e, what) from None
    _check_stat(path, st, what, max_bytes)


def open_input(path: str | os.PathLike[str], what: str = "file", max_bytes: int | None = None) -> BinaryIO:
    """``path`` opened for binary reading, once it is known to be a regular file within ``max_bytes``.

    The file is opened without blocking (opening a FIFO for reading would otherwise wait for
    a writer) and checked on the open descriptor, so what is checked is what is read.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except IsADirectoryError:
        raise FormatError(path, f"is a folder, not a {what} (facts reads regular files only)") from None
    except OSError as e:
        raise _os_error(path, e, what) from None
    try:
        _check_stat(path, os.fstat(fd), what, max_bytes)
        fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_input(path: str | os.PathLike[str], what: str = "file", max_bytes: int | None = None) -> bytes:
    """All of ``path``'s bytes (a regular file of at most ``max_bytes``; see :func:`open_input`)."""
    with open_input(path, what, max_bytes) as f:
        try:
            return f.read()
        except OSError as e:
            raise _os_error(path, e, what) from None


def read_head(path: str | os.PathLike[str], n: int, what: str = "file") -> bytes:
    """The first ``n`` bytes of regular file ``path`` (fewer when it is shorter), whatever its size."""
    with open_input(path, what) as f:
        try:
            return f.read(n)
        except OSError as e:
            raise _os_error(path, e, what) from None

