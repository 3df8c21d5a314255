"""JSON that facts reads: bounded in size and nesting, then checked against a schema.

A JSON file from outside (an Audio2Face export, a manifest line, an edited ``meta.json`` or
model card) can be nested 100,000 deep (Python's parser then raises ``RecursionError``), hold
strings where numbers belong, or numbers no program should act on (``fps: 0``,
``window: -3``, ``n: 1e9``). :func:`loads` measures the nesting before parsing and refuses
more than :data:`facts.toolkit.limits.MAX_JSON_DEPTH` levels; :func:`read_json` reads a
regular file of at most :data:`~facts.toolkit.limits.MAX_JSON_BYTES` first
(:mod:`facts.toolkit.input_files`). Either checks the result against a schema when given one.

A schema is built from :class:`Num`, :class:`Str`, :class:`Bool`, :class:`List`,
:class:`Obj`, :class:`Map`, :class:`Nullable` and :data:`ANY`; :func:`check` applies one and
returns the value. Objects may hold keys the schema does not name (newer writers add them).

Raises :class:`~facts.toolkit.errors.FormatError` naming the source, the line of a syntax
error, or the field and what it must be (``model card field 'fps' must be a number above 0
and at most 1000, got 0``).
"""

from __future__ import annotations

import json
import math
import os
import re
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import limits
from .errors import FormatError
from .input_files import read_input

# A JSON string, written as the unrolled loop so long strings match in linear time.
_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"')
_BRACKETS = str.maketrans({c: None for c in map(chr, range(128)) if c not in "[]{}"})


class _Bad(Exception):
    """A value that does not fit its schema: where (a field path) and what it must be."""

    def __init__(self, where: str, message: str) -> None:
        super().__init__(message)
        self.where = where
        self.message = message


def _shown(value: Any) -> str:
    text = json.dumps(value) if not isinstance(value, float) or math.isfinite(value) else repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


class Spec(ABC):
    """A schema: :meth:`check` raises ``_Bad`` for a value that does not fit."""

    @abstractmethod
    def check(self, value: Any, where: str) -> None:
        """Raise for a value that does not fit (``where`` is its field path)."""


@dataclass(frozen=True)
class _Any(Spec):
    def check(self, value: Any, where: str) -> None:
        return None


ANY: Spec = _Any()
"""Any JSON value."""


@dataclass(frozen=True)
class Num(Spec):
    """A finite number (never a boolean) from ``lo`` to ``hi``; ``above`` makes ``lo`` exclusive;
    ``whole`` asks for an integer value; ``finite=False`` also takes NaN and the infinities
    (written by Python's ``json`` as ``NaN``, ``Infinity``)."""

    lo: float | None = None
    hi: float | None = None
    above: bool = False
    whole: bool = False
    finite: bool = True

    def _wanted(self) -> str:
        kind = "a whole number" if self.whole else "a number"
        parts = []
        if self.lo is not None:
            parts.append(f"{'above' if self.above else 'at least'} {self.lo:g}")
        if self.hi is not None:
            parts.append(f"at most {self.hi:g}")
        return kind + (" " + " and ".join(parts) if parts else "")

    def check(self, value: Any, where: str) -> None:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        # An int is never converted to a float: one of 400 digits would overflow it.
        if ok and isinstance(value, float) and not math.isfinite(value):
            ok = not self.finite and self.lo is None and self.hi is None and not self.whole
        if ok and self.whole:
            ok = isinstance(value, int) or value.is_integer()
        if ok and self.lo is not None:
            ok = value > self.lo if self.above else value >= self.lo
        if ok and self.hi is not None:
            ok = value <= self.hi
        if not ok:
            raise _Bad(where, f"must be {self._wanted()}, got {_shown(value)}")


@dataclass(frozen=True)
class Str(Spec):
    """A string; ``empty=False`` refuses ``""``; ``choices`` lists the allowed ones."""

    empty: bool = False
    choices: tuple[str, ...] | None = None

    def check(self, value: Any, where: str) -> None:
        if not isinstance(value, str):
            raise _Bad(where, f"must be a string, got {_shown(value)}")
        if not self.empty and not value:
            raise _Bad(where, "must not be empty")
        if self.choices is not None and value not in self.choices:
            raise _Bad(where, f"must be one of {', '.join(self.choices)}, got {_shown(value)}")


@dataclass(frozen=True)
class Bool(Spec):
    """``true`` or ``false``."""

    def check(self, value: Any, where: str) -> None:
        if not isinstance(value, bool):
            raise _Bad(where, f"must be true or false, got {_shown(value)}")


@dataclass(frozen=True)
class List(Spec):
    """A list of ``item``, from ``min_len`` to ``max_len`` long; ``unique`` refuses repeats."""

    item: Spec = ANY
    min_len: int = 0
    max_len: int | None = None
    unique: bool = False

    def check(self, value: Any, where: str) -> None:
        if not isinstance(value, list):
            raise _Bad(where, f"must be a list, got {_shown(value)}")
        if len(value) < self.min_len:
            raise _Bad(where, f"must hold at least {self.min_len} item{'s' * (self.min_len != 1)}, got {len(value)}")
        if self.max_len is not None and len(value) > self.max_len:
            raise _Bad(where, f"must hold at most {self.max_len} items, got {len(value)}")
        if self.item is not ANY:
            for i, v in enumerate(value):
                self.item.check(v, f"{where}[{i}]")
        if self.unique:
            seen: set[str] = set()
            for v in value:
                key = json.dumps(v, sort_keys=True)
                if key in seen:
                    raise _Bad(where, f"holds {_shown(v)} twice")
                seen.add(key)


@dataclass(frozen=True)
class Obj(Spec):
    """An object with the ``required`` keys (and, when present, the ``optional`` ones) fitting
    their schemas; other keys are allowed."""

    required: Mapping[str, Spec] = field(default_factory=dict)
    optional: Mapping[str, Spec] = field(default_factory=dict)

    def check(self, value: Any, where: str) -> None:
        if not isinstance(value, dict):
            raise _Bad(where, f"must be an object, got {_shown(value)}")
        for key, spec in self.required.items():
            if key not in value:
                raise _Bad(_join(where, key), "is missing")
            spec.check(value[key], _join(where, key))
        for key, spec in self.optional.items():
            if key in value:
                spec.check(value[key], _join(where, key))


@dataclass(frozen=True)
class Map(Spec):
    """An object of any keys whose values all fit ``value``."""

    value: Spec = ANY

    def check(self, value: Any, where: str) -> None:
        if not isinstance(value, dict):
            raise _Bad(where, f"must be an object, got {_shown(value)}")
        for k, v in value.items():
            self.value.check(v, _join(where, k))


@dataclass(frozen=True)
class Nullable(Spec):
    """``null`` or a value fitting ``spec``."""

    spec: Spec = ANY

    def check(self, value: Any, where: str) -> None:
        if value is not None:
            self.spec.check(value, where)


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else str(key)


def check(value: Any, spec: Spec, source: str | os.PathLike[str] | None, what: str, line: int | None = None) -> Any:
    """``value`` when it fits ``spec``; else a :class:`FormatError` naming ``what`` (e.g.
    ``"model card"``) and the field."""
    try:
        spec.check(value, "")
    except _Bad as e:
        subject = f"{what} field {e.where!r}" if e.where else what
        raise FormatError(source, f"{subject} {e.message}", line=line) from None
    return value


def nesting_depth(text: str) -> int:
    """How deeply the arrays and objects of JSON ``text`` nest (brackets inside strings do not count)."""
    brackets = _STRING.sub("", text).translate(_BRACKETS)
    if not brackets:
        return 0
    codes = np.frombuffer(brackets.encode("ascii"), np.uint8)
    steps = np.where((codes == ord("[")) | (codes == ord("{")), 1, -1)
    return int(np.cumsum(steps).max())


def loads(
    text: str | bytes,
    source: str | os.PathLike[str] | None,
    what: str = "JSON",
    spec: Spec | None = None,
    line: int | None = None,
) -> Any:
    """Parse JSON ``text`` from ``source`` (``line``: where it starts, for a manifest's lines),
    refusing deep nesting (see the module doc) and checking ``spec`` when given."""
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8-sig")
        except UnicodeDecodeError as e:
            raise FormatError(source, f"{what} is not UTF-8 text (byte {e.start})", line=line) from None
    depth = nesting_depth(text)
    if depth > limits.MAX_JSON_DEPTH:
        raise FormatError(source, f"{what} nests {depth} levels deep, more than the {limits.MAX_JSON_DEPTH} facts "
                          "reads (a damaged or hostile file?)", line=line)
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        at = e.lineno if line is None else line + e.lineno - 1
        raise FormatError(source, f"{what} is not valid JSON ({e.msg})", line=at) from None
    except (RecursionError, ValueError) as e:  # ValueError: an integer of over 4300 digits
        raise FormatError(source, f"{what} cannot be read ({type(e).__name__}: {str(e)[:80]})", line=line) from None
    return value if spec is None else check(value, spec, source, what, line)


def read_json(path: str | os.PathLike[str], what: str = "JSON file", spec: Spec | None = None,
              max_bytes: int | None = None) -> Any:
    """Read and parse JSON file ``path`` (a regular file of at most ``max_bytes``, by default
    :data:`~facts.toolkit.limits.MAX_JSON_BYTES`), checking ``spec`` when given."""
    data = read_input(path, what, limits.MAX_JSON_BYTES if max_bytes is None else max_bytes)
    return loads(data, path, what, spec)

