"""The exceptions the toolkit raises.

Every error a user can cause is a :class:`FactsError`; the CLI prints its message on one line
and exits non-zero (tracebacks only with ``--debug``). Messages name the file and, where it
applies, the line or frame and the column, so the user can go straight to the problem.
:func:`first_sentence` shortens a library's exception to what fits in such a line.
"""

from __future__ import annotations

import re
from os import PathLike


class FactsError(Exception):
    """A problem with the user's input or environment, reported as one clear line."""


class FormatError(FactsError):
    """A file that cannot be read as the format it claims to be.

    ``where`` names the position: ``line 12``, ``frame 40`` and ``column 'jawOpen'`` are
    joined after the path as ``path: line 12, column 'jawOpen': message``.
    """

    def __init__(
        self,
        path: str | PathLike[str] | None,
        message: str,
        *,
        line: int | None = None,
        frame: int | None = None,
        column: str | int | None = None,
    ) -> None:
        self.path = None if path is None else str(path)
        self.line = line
        self.frame = frame
        self.column = column
        self.reason = message
        where = []
        if line is not None:
            where.append(f"line {line}")
        if frame is not None:
            where.append(f"frame {frame}")
        if column is not None:
            where.append(f"column {column!r}" if isinstance(column, str) else f"column {column}")
        head = self.path or "<input>"
        if where:
            head += ": " + ", ".join(where)
        super().__init__(f"{head}: {message}")

    def __reduce__(self):  # keyword-only fields: rebuild explicitly so errors cross process pools
        return (_rebuild_format_error, (self.path, self.reason, self.line, self.frame, self.column))


def _rebuild_format_error(path, reason, line, frame, column) -> FormatError:
    return FormatError(path, reason, line=line, frame=frame, column=column)


class SchemaVersionError(FactsError):
    """A file written by a newer (or unknown) version of a format this build does not read."""

    def __init__(self, path: str | PathLike[str] | None, schema: str, found: object, known: tuple[int, ...]) -> None:
        self._args = (path, schema, found, known)
        known_s = ", ".join(str(k) for k in known)
        super().__init__(
            f"{path or '<input>'}: {schema} schema version {found!r} is not one this facts reads "
            f"(known: {known_s}); upgrade facts or re-create the file"
        )

    def __reduce__(self):
        return (SchemaVersionError, self._args)


class MissingDependencyError(FactsError):
    """An optional package is needed for what was asked; the message says what to install."""

    def __init__(self, package: str, purpose: str, extra: str | None = None) -> None:
        self._args = (package, purpose, extra)
        hint = f"pip install 'facts[{extra}]'" if extra else f"pip install {package}"
        super().__init__(f"{purpose} needs the optional package '{package}': {hint}")

    def __reduce__(self):
        return (MissingDependencyError, self._args)


def first_sentence(e: BaseException, limit: int = 200) -> str:
    """The first sentence of ``e``'s message (its type's name when it has none), without a leading
    ``[file.cc:123]`` source location: libraries' messages run to paragraphs of advice, and a
    :class:`FactsError` quoting one must stay one line."""
    text = re.sub(r"^\[[^\]]*\]\s*", "", str(e).strip())
    first = text.splitlines()[0].split(". ")[0] if text else type(e).__name__
    return first if len(first) <= limit else first[: limit - 3] + "..."
