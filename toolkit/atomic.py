"""Atomic writes: a file or directory appears complete under its final name, or not at all.

:func:`atomic_file` and :func:`atomic_dir` yield a temporary path beside the destination
(``.NAME.tmp-PID-XXXXXXXX``); on success it is renamed to the destination, on any exception it
is removed. An interrupted run therefore never leaves something that looks valid, and a
temporary that a killed run left behind (its process is gone) is removed, with a note on
stderr, the next time an output is written into its folder (:func:`remove_stale_temporaries`).

Failures of the file system itself (permission denied, no space left, read-only disk) become
one :class:`~facts.toolkit.errors.FactsError` naming the real output and the reason, never
the temporary. Files get the usual mode (0666 less the umask) whichever library wrote them.
:func:`atomic_dir` never replaces a folder that appeared while it worked, and replaces an
existing one only with ``overwrite`` (after an optional ``check_replace``).
:func:`reserve_name` claims a name for the length of a slow job (exclusive create), so two
concurrent writers never pick the same one.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import stat
import sys
import time
import uuid
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, suppress
from pathlib import Path

from .errors import FactsError
from .input_files import kind_of_mode

_UMASK = os.umask(0)
os.umask(_UMASK)
# Errors of the file system that say nothing about the data being written.
_FS_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM, errno.EIO}
_REASONS = {errno.ENOSPC: "no space left on the device", errno.EDQUOT: "disk quota exceeded",
            errno.EROFS: "read-only file system", errno.EACCES: "permission denied",
            errno.EPERM: "permission denied", errno.EFBIG: "file too large for the file system"}


def _temp_beside(dest: Path) -> Path:
    return dest.with_name(f".{dest.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def _say(message: str) -> None:
    sys.stderr.write(f"facts: note: {message}\n")
    sys.stderr.flush()


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this machine (a permission error means it does)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


_TEMP = re.compile(r"^\.(?P<name>.+)\.tmp-(?P<pid>\d+)-[0-9a-f]{8}")
# Folders already swept by this process: a batch writing thousands of files into one folder
# lists it once, not once per file.
_swept: set[Path] = set()


def remove_stale_temporaries(dest: str | os.PathLike[str], say: Callable[[str], None] = _say) -> list[Path]:
    """Remove the hidden temporaries beside ``dest`` whose writing process is gone; return them.

    Runs once per folder and process (the first write there); temporaries of live processes
    (another writer at work) are left alone.
    """
    folder = Path(dest).parent
    try:
        key = folder.resolve()
        if key in _swept:
            return []
        _swept.add(key)
        entries = [e.name for e in os.scandir(folder) if e.name.startswith(".") and ".tmp-" in e.name]
    except OSError:
        return []
    removed = []
    for name in entries:
        m = _TEMP.match(name)
        pid = int(m.group("pid")) if m else 0
        if not m or pid == os.getpid() or process_alive(pid):
            continue
        p = folder / name
        with suppress(OSError):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(p)
            say(f"removed {p}, left by an interrupted run (process {pid} is gone)")
    return removed


def os_error_reason(e: OSError) -> str:
    """A short reason for a file system error: "no space left on the device", "permission denied" ..."""
    return _REASONS.get(e.errno or 0, e.strerror or str(e))


# The inputs of the running command, (st_dev, st_ino) -> (path, role); a stack of tables.
_protected: list[dict[tuple[int, int], tuple[Path, str]]] = []


@contextmanager
def protect_inputs(inputs: Mapping[str | os.PathLike[str], str]) -> Iterator[None]:
    """While the block runs, refuse any output that is one of ``inputs`` (path -> its role in
    messages, e.g. ``"--textgrid"``); paths that are not existing regular files are ignored."""
    table: dict[tuple[int, int], tuple[Path, str]] = {}
    for path, role in inputs.items():
        try:
            st = os.stat(path)
        except OSError:
            continue
        if stat.S_ISREG(st.st_mode):
            table[(st.st_dev, st.st_ino)] = (Path(path).resolve(), role)
    _protected.append(table)
    try:
        yield
    finally:
        _protected.remove(table)


def check_replaceable(dest: str | os.PathLike[str]) -> None:
    """Refuse to write ``dest`` when it is a FIFO, device or socket, or one of the protected
    inputs (see the module doc); a missing ``dest``, a regular file or a folder passes."""
    try:
        st = os.stat(dest)
    except OSError:
        return  # nothing there (or unreachable: the write itself says why)
    if not (stat.S_ISREG(st.st_mode) or stat.S_ISDIR(st.st_mode)):
        raise FactsError(f"{dest}: is {kind_of_mode(st.st_mode)}; facts writes regular files and never replaces "
                         "one of these (name a file to write)")
    for table in _protected:
        hit = table.get((st.st_dev, st.st_ino))
        if hit is not None:
            same = "" if Path(dest).resolve() == hit[0] else f", {hit[0]}"
            raise FactsError(f"{dest}: is an input of this command ({hit[1]}{same}); refusing to write over it "
                             "(name another output)")


def _check_folder_replaceable(dest: Path) -> None:
    """Refuse to replace folder ``dest`` when a protected input lies inside it."""
    root = dest.resolve()
    for table in _protected:
        for path, role in table.values():
            if path.is_relative_to(root):
                raise FactsError(f"{dest}: holds an input of this command ({role}, {path}); refusing to replace it")


def _is_ours(e: OSError, tmp: Path, dest: Path) -> bool:
    """Whether ``e`` is the file system refusing the output (not a problem with an input)."""
    code = e.errno or 0
    if e.filename is None:
        return code in _FS_ERRNOS
    for name in (e.filename, e.filename2):
        if name is None:
            continue
        p = Path(os.fsdecode(name))
        if p in (tmp, dest) or p.is_relative_to(tmp) or (code in _FS_ERRNOS and p.parent == dest.parent):
            return True
    return False


def _make_parent(dest: Path) -> None:
    """Create ``dest``'s folder, or a FactsError when a file or permissions stand in the way."""
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise FactsError(f"{dest}: cannot write here: a file stands where a folder of its path should be") from None
    except OSError as e:
        raise FactsError(f"{dest}: cannot create its folder ({os_error_reason(e)})") from None


def _remove(tmp: Path) -> None:
    with suppress(OSError):
        if tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp, ignore_errors=True)
        elif tmp.exists() or tmp.is_symlink():
            tmp.unlink()


def _is_ours_any(e: OSError, pairs: list[tuple[Path, Path]]) -> Path | None:
    """The output whose write failed with ``e`` when the file system refused it, else None
    (the one ``e`` names, else the first whose folder refused it)."""
    named = {os.fsdecode(n) for n in (e.filename, e.filename2) if n is not None}
    ours = [dest for tmp, dest in pairs if _is_ours(e, tmp, dest)]
    exact = [dest for tmp, dest in pairs if dest in ours and named & {str(tmp), str(dest)}]
    return (exact or ours or [None])[0]


@contextmanager
def atomic_file(dest: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path; rename it to ``dest`` when the block succeeds.

    The parent directory is created if needed; an existing folder at ``dest`` is an error, and
    so is anything :func:`check_replaceable` refuses. The temporary keeps ``dest``'s suffix so
    libraries that choose behaviour by extension (``np.save``, ``np.savez``) do not add one.
    """
    with atomic_files(dest) as (tmp,):
        yield tmp


@contextmanager
def atomic_files(*dests: str | os.PathLike[str]) -> Iterator[tuple[Path, ...]]:
    """Yield one temporary path per destination; rename them all when the block succeeds.

    Like :func:`atomic_file` for files that belong together: if any of them cannot be
    written or renamed, the ones already renamed are put back as they were (an old file
    that was replaced is restored), so either all appear or none does.
    """
    paths = [Path(d) for d in dests]
    for dest in paths:
        if dest.is_dir():
            raise FactsError(f"{dest}: is a folder, not a file (name a file to write)")
        check_replaceable(dest)
        _make_parent(dest)
        remove_stale_temporaries(dest)
    pairs = []
    for dest in paths:
        tmp = _temp_beside(dest)
        pairs.append((tmp.with_name(tmp.name + dest.suffix), dest))
    try:
        yield tuple(tmp for tmp, _ in pairs)
        for tmp, dest in pairs:
            if not tmp.exists():
                raise FactsError(f"{dest}: nothing was written")
            os.chmod(tmp, 0o666 & ~_UMASK)
        _rename_all(pairs)
    except OSError as e:
        dest = _is_ours_any(e, pairs)
        if dest is not None:
            raise FactsError(f"{dest}: cannot write it ({os_error_reason(e)})") from None
        raise
    finally:
        for tmp, _ in pairs:
            _remove(tmp)


def _rename_all(pairs: list[tuple[Path, Path]]) -> None:
    """Rename each temporary onto its destination; on a failure undo the renames already done.

    Every destination but the last is first hard-linked (copied where links fail) to a
    backup, so undoing restores its old content; the last needs none (nothing follows it).
    """
    done: list[tuple[Path, Path | None]] = []
    try:
        for k, (tmp, dest) in enumerate(pairs):
            backup = None
            if k < len(pairs) - 1 and dest.exists():
                backup = _temp_beside(dest)
                try:
                    os.link(dest, backup)
                except OSError:
                    shutil.copy2(dest, backup)
            try:
                os.replace(tmp, dest)
            except BaseException:
                if backup is not None:
                    _remove(backup)
                raise
            done.append((dest, backup))
    except BaseException:
        for dest, backup in reversed(done):
            with suppress(OSError):
                if backup is not None:
                    os.replace(backup, dest)
                else:
                    dest.unlink()
        raise
    for _, backup in done:
        if backup is not None:
            _remove(backup)


@contextmanager
def atomic_dir(
    dest: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    check_replace: Callable[[Path], None] | None = None,
) -> Iterator[Path]:
    """Yield a fresh temporary directory; rename it to ``dest`` when the block succeeds.

    An existing ``dest`` is an error unless ``overwrite``; then ``check_replace(dest)`` (which
    raises to refuse) runs before the work and again just before the old folder is replaced
    by the complete new one. A folder that appears at ``dest`` while the block runs is never
    replaced without ``overwrite``. An existing file at ``dest`` is always an error.
    """
    dest = Path(dest)
    check_replaceable(dest)
    if dest.exists() and not dest.is_dir():
        # Never let --force turn a mistyped output name into a deleted input file.
        raise FactsError(f"{dest}: is a file, not a folder (name a folder to write)")
    if dest.exists() and not overwrite:
        raise FactsError(f"{dest}: already exists (pass --force to replace it)")
    if dest.exists():
        if check_replace is not None:
            check_replace(dest)
        _check_folder_replaceable(dest)
    _make_parent(dest)
    remove_stale_temporaries(dest)
    tmp = _temp_beside(dest)
    try:
        tmp.mkdir()
        yield tmp
        if dest.exists() and overwrite:
            if check_replace is not None:
                check_replace(dest)
            old = _temp_beside(dest)
            os.replace(dest, old)
            os.replace(tmp, dest)
            _remove(old)  # a folder, or the link that named one
        else:
            _rename_no_replace(tmp, dest)
    except OSError as e:
        if _is_ours(e, tmp, dest):
            raise FactsError(f"{dest}: cannot write it ({os_error_reason(e)})") from None
        raise
    finally:
        _remove(tmp)


def _rename_no_replace(tmp: Path, dest: Path) -> None:
    """Rename folder ``tmp`` to ``dest``, refusing if ``dest`` appeared meanwhile.

    ``rename`` onto a non-empty folder fails, so only an empty one could be replaced between
    the check and the rename; a finished writer's folder is never empty.
    """
    appeared = FactsError(f"{dest}: appeared while this was being written (another run?); "
                          "nothing was replaced (pass --force to replace it)")
    if dest.exists():
        raise appeared
    try:
        os.rename(tmp, dest)
    except OSError as e:
        if e.errno in (errno.ENOTEMPTY, errno.EEXIST, errno.ENOTDIR, errno.EISDIR):
            raise appeared from None
        raise


@contextmanager
def reserve_name(dest: str | os.PathLike[str]) -> Iterator[bool]:
    """Claim ``dest`` for the block by creating ``.NAME.reserved`` exclusively.

    Yields True when the claim succeeded (``dest`` did not exist and nobody else holds it),
    False otherwise; the reservation is removed on exit. A reservation whose process is gone
    is removed, with a note.
    """
    dest = Path(dest)
    marker = dest.with_name(f".{dest.name}.reserved")
    _make_parent(dest)
    for _ in range(2):
        try:
            fd = os.open(marker, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            try:
                pid = int(marker.read_text(encoding="ascii").strip() or "0")
            except (OSError, ValueError):
                pid = 0
            if pid and process_alive(pid):
                yield False
                return
            if not pid and _fresh(marker):
                # Just created by another writer that has not written its pid yet: taken.
                yield False
                return
            with suppress(OSError):
                marker.unlink()
                _say(f"removed {marker}, left by an interrupted run (process {pid or 'unknown'} is gone)")
            continue
        except OSError as e:
            raise FactsError(f"{dest}: cannot write here ({os_error_reason(e)})") from None
        try:
            os.write(fd, str(os.getpid()).encode("ascii"))
        finally:
            os.close(fd)
        try:
            yield not dest.exists()
        finally:
            with suppress(OSError):
                marker.unlink()
        return
    yield False


def _fresh(path: Path, seconds: float = 60.0) -> bool:
    """Whether ``path`` was modified in the last ``seconds`` (False when it is gone)."""
    try:
        return time.time() - path.stat().st_mtime < seconds
    except OSError:
        return False
