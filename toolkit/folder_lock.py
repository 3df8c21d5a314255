"""One writer at a time in an output folder: a training run, a batch transfer's output.

Two ``facts train --run r`` at once would interleave ``metrics.jsonl`` and leave ``final``
from one seed and ``best`` from the other; two batch transfers into one folder would leave
some takes of each. :func:`folder_lock` holds an exclusive ``flock`` on ``FOLDER/.facts.lock``
for the block (the file records the holder's process id, for the message): a second writer
is refused at once, with one line naming the folder and the process that holds it. The
kernel releases the lock when its process dies, so a run killed with ``kill -9`` never
blocks the next one; the lock file is removed when the block ends (a killed run leaves it
behind, unlocked, and the next writer takes it over). A folder the lock created is removed
again when the block leaves it empty (a run that failed at once leaves nothing). A block asked
to be ``reentrant`` inside another block of the same thread on the same folder (the CLI's lock
around a trainer that locks its run itself) holds that one; any other second lock is refused.

Raises :class:`~facts.toolkit.errors.FactsError`.
"""

from __future__ import annotations

import fcntl
import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

from .atomic import os_error_reason
from .errors import FactsError

LOCK_NAME = ".facts.lock"
# The folders this process holds (real path, thread), for a reentrant block nested in one of them.
_HELD: set[tuple[str, int]] = set()


def _holder(fd: int) -> str:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return ""
    return f" (process {text})" if text.isdigit() else ""


@contextmanager
def folder_lock(folder: str | os.PathLike[str], what: str = "output folder", enabled: bool = True,
                reentrant: bool = False) -> Iterator[Path]:
    """Hold ``folder``'s lock for the block (creating the folder if needed); yield the folder.

    ``what`` names the folder in the refusal ("training run"); ``enabled=False`` takes no
    lock (the other ranks of a multi-process run, whose main process holds it);
    ``reentrant=True`` holds the lock of an enclosing block of this thread on ``folder``, if any.
    """
    folder = Path(folder)
    if not enabled:
        yield folder
        return
    key = (os.path.realpath(folder), threading.get_ident())
    if reentrant and key in _HELD:
        yield folder
        return
    if folder.exists() and not folder.is_dir():
        raise FactsError(f"{folder}: is a file; the {what} must be a folder")
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FactsError(f"{folder}: cannot create the {what} ({os_error_reason(e)})") from None
    lock = folder / LOCK_NAME
    fd = _acquire(lock, folder, what)
    _HELD.add(key)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode("ascii"), 0)
        yield folder
    finally:
        _HELD.discard(key)
        with suppress(OSError):
            lock.unlink()
        os.close(fd)
        if created:
            with suppress(OSError):
                folder.rmdir()  # only when empty: the block wrote nothing


def _acquire(lock: Path, folder: Path, what: str) -> int:
    """An open descriptor of ``lock`` holding its exclusive flock."""
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        except OSError as e:
            raise FactsError(f"{folder}: cannot lock the {what} ({os_error_reason(e)})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            os.close(fd)
            raise FactsError(f"{folder}: another facts process{holder} is writing this {what} now; wait for it "
                             f"to finish or choose another folder") from None
        except OSError as e:
            os.close(fd)
            raise FactsError(f"{folder}: cannot lock the {what} ({os_error_reason(e)})") from None
        # The previous holder may have removed the file between our open and our lock: then
        # we hold a lock on a name nobody else will see, so open the file anew.
        try:
            if os.stat(lock).st_ino == os.fstat(fd).st_ino:
                return fd
        except FileNotFoundError:
            pass
        os.close(fd)
