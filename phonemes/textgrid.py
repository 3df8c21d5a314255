"""Praat TextGrid files: read and write interval (and point) tiers.

Offers :func:`read_textgrid`, :func:`write_textgrid`, and the :class:`TextGrid`,
:class:`Interval` and :class:`Point` values they exchange. Both of Praat's text forms are
read: the long ("full") form with ``xmin = 0`` style labels and the short form of bare
values, in UTF-8 (with or without a byte-order mark) or UTF-16 (with a byte-order mark).
Praat's binary form is refused with a clear message.

Reading works on tokens, as Praat itself does: quoted strings (``""`` inside one stands for a
quote, and strings may span lines), numbers and ``<exists>``/``<absent>`` flags are values;
``key =`` labels, ``[n]`` indices and ``!`` comments are skipped. In the long form the label
before each value is checked, so a shuffled file fails on the line where it goes wrong.

Interval tiers map their name to a list of :class:`Interval` (start, end, label) in time
order; point tiers ("TextTier") are kept apart in ``point_tiers``. Writing puts interval
tiers first, then point tiers, and fills any gap in an interval tier with an empty interval,
since Praat requires a tier's intervals to tile it. Writes are atomic.

Raises :class:`~facts.toolkit.errors.FormatError` (naming file and line) for malformed
input: a missing or unexpected value, intervals out of order or overlapping, a duplicate tier
name, a tier class other than IntervalTier/TextTier, or an undecodable file.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from facts.toolkit import limits
from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.input_files import read_input

# Intervals may touch; this much overlap is float noise, not an error (Praat writes 17 digits).
_EPS = 1e-9
# What float() reads but no time can be: nan, inf, infinity (any case, any sign).
_NOT_FINITE = re.compile(r"[+-]?(nan|inf|infinity)", re.IGNORECASE)
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


class Interval(NamedTuple):
    """A labelled span of an interval tier, in seconds."""

    start: float
    end: float
    label: str


class Point(NamedTuple):
    """A labelled instant of a point tier, in seconds."""

    time: float
    mark: str


@dataclass(eq=True)
class TextGrid:
    """A TextGrid: its time domain and its tiers, in file order within each kind."""

    xmin: float
    xmax: float
    tiers: dict[str, list[Interval]] = field(default_factory=dict)
    point_tiers: dict[str, list[Point]] = field(default_factory=dict)

    def tier(self, name: str) -> list[Interval]:
        """The intervals of tier ``name``; :class:`FactsError` naming the tiers there are."""
        try:
            return self.tiers[name]
        except KeyError:
            have = ", ".join(repr(n) for n in self.tiers) or "none"
            raise FactsError(f"the TextGrid has no interval tier {name!r} (interval tiers: {have})") from None


class _Token(NamedTuple):
    kind: str  # "str", "num" or "flag"
    value: str
    line: int
    key: str | None  # the label before the value in the long form, e.g. "xmin"


def _decode(path: Path, data: bytes) -> str:
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        codec = "utf-16"
    elif data.startswith(b"\xef\xbb\xbf"):
        codec = "utf-8-sig"
    else:
        codec = "utf-8"
    try:
        return data.decode(codec)
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1 if codec != "utf-16" else None
        raise FormatError(path, f"not valid {codec.replace('-sig', '')} text ({e.reason})", line=line) from None


def _tokens(path: Path, text: str) -> Iterator[_Token]:
    i, n, line = 0, len(text), 1
    words: list[str] = []
    while i < n:
        c = text[i]
        if c == "\n":
            line += 1
            i += 1
        elif c.isspace():
            i += 1
        elif c == "!":
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif c == '"':
            start_line, j, parts = line, i + 1, []
            while True:
                k = text.find('"', j)
                if k < 0:
                    raise FormatError(path, "unterminated string", line=start_line)
                parts.append(text[j:k])
                if k + 1 < n and text[k + 1] == '"':
                    parts.append('"')
                    j = k + 2
                    continue
                break
            value = "".join(parts)
            line += text.count("\n", i, k + 1)
            i = k + 1
            yield _Token("str", value, start_line, _key(words))
            words = []
        elif c == "[":
            k = text.find("]", i)
            if k < 0:
                raise FormatError(path, "unclosed '['", line=line)
            i = k + 1
        else:
            j = i
            while j < n and not text[j].isspace() and text[j] not in '"![':
                j += 1
            word = text[i:j]
            i = j
            if word in ("<exists>", "<absent>"):
                yield _Token("flag", word, line, _key(words))
                words = []
            elif _NUMBER.fullmatch(word):
                yield _Token("num", word, line, _key(words))
                words = []
            elif _NOT_FINITE.fullmatch(word):
                what = f"{_key(words)} = {word}" if _key(words) else word
                raise FormatError(path, f"{what}: a time must be a finite number of seconds", line=line)
            else:
                words.append(word)


def _key(words: list[str]) -> str | None:
    """The label a long-form value carries: the word before '=' (or 'tiers?' for the flag)."""
    words = [w for w in words if w not in ("=", ":")]
    if not words:
        return None
    return words[-1].rstrip("=:").strip()


class _Parser:
    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.tokens = list(_tokens(path, text))
        self.text = text
        self.pos = 0

    def _next(self, kind: str, keys: tuple[str, ...], what: str) -> _Token:
        if self.pos >= len(self.tokens):
            last = self.tokens[-1].line if self.tokens else 1
            raise FormatError(self.path, f"the file ends where {what} was expected", line=last)
        tok = self.tokens[self.pos]
        self.pos += 1
        if tok.kind != kind:
            shown = f'"{tok.value}"' if tok.kind == "str" else tok.value
            raise FormatError(self.path, f"expected {what}, found {shown}", line=tok.line)
        if keys and tok.key is not None and tok.key not in keys:
            raise FormatError(self.path, f"expected {what} ({keys[0]} = ...), found '{tok.key} ='", line=tok.line)
        return tok

    def num(self, keys: tuple[str, ...], what: str) -> tuple[float, int]:
        tok = self._next("num", keys, what)
        value = float(tok.value)
        if not math.isfinite(value):
            raise FormatError(self.path, f"{what} must be a finite number of seconds, found {tok.value}", line=tok.line)
        return value, tok.line

    def count(self, keys: tuple[str, ...], what: str) -> int:
        tok = self._next("num", keys, what)
        try:
            value = int(tok.value)
        except ValueError:
            raise FormatError(self.path, f"{what} must be a whole number, found {tok.value}", line=tok.line) from None
        if value < 0:
            raise FormatError(self.path, f"{what} must not be negative, found {value}", line=tok.line)
        return value

    def string(self, keys: tuple[str, ...], what: str) -> tuple[str, int]:
        tok = self._next("str", keys, what)
        return tok.value, tok.line

    def parse(self) -> TextGrid:
        if not self.tokens:
            if not self.text.strip():
                raise FormatError(self.path, "empty file: not a TextGrid")
            lines = self.text.splitlines()
            line = next(i for i, text_line in enumerate(lines, start=1) if text_line.strip())
            shown = lines[line - 1].strip()[:40]
            raise FormatError(self.path, f"not a TextGrid: no 'File type = \"ooTextFile\"' header, found {shown!r}",
                              line=line)
        file_type, line = self.string(("type",), 'File type = "ooTextFile"')
        if file_type not in ("ooTextFile", "ooTextFile short"):
            raise FormatError(self.path, f"file type {file_type!r} is not a Praat text file", line=line)
        obj, line = self.string(("class",), 'Object class = "TextGrid"')
        if obj.split()[0] != "TextGrid":
            raise FormatError(self.path, f"object class {obj!r} is not TextGrid", line=line)
        xmin, _ = self.num(("xmin",), "the TextGrid's xmin")
        xmax, line = self.num(("xmax",), "the TextGrid's xmax")
        if xmax < xmin:
            raise FormatError(self.path, f"xmax {xmax} is before xmin {xmin}", line=line)
        tg = TextGrid(xmin, xmax)
        flag = self._next("flag", ("tiers?", "tiers"), "<exists> or <absent>")
        if flag.value == "<absent>":
            return tg
        for _ in range(self.count(("size",), "the number of tiers")):
            self._tier(tg)
        if self.pos < len(self.tokens):
            raise FormatError(self.path, "unexpected content after the last tier", line=self.tokens[self.pos].line)
        return tg

    def _tier(self, tg: TextGrid) -> None:
        cls, cls_line = self.string(("class",), "a tier class")
        name, name_line = self.string(("name",), "a tier name")
        if name in tg.tiers or name in tg.point_tiers:
            raise FormatError(self.path, f"duplicate tier name {name!r}", line=name_line)
        self.num(("xmin",), "the tier's xmin")
        self.num(("xmax",), "the tier's xmax")
        if cls == "IntervalTier":
            n = self.count(("size",), "the number of intervals")
            intervals: list[Interval] = []
            for _ in range(n):
                start, line = self.num(("xmin",), "an interval's xmin")
                end, _ = self.num(("xmax",), "an interval's xmax")
                label, _ = self.string(("text",), "an interval's text")
                if end < start:
                    raise FormatError(self.path, f"tier {name!r}: interval ends ({end}) before it starts ({start})",
                                      line=line)
                if intervals and start < intervals[-1].end - _EPS:
                    raise FormatError(
                        self.path,
                        f"tier {name!r}: interval starting at {start} overlaps the one ending at {intervals[-1].end}",
                        line=line,
                    )
                intervals.append(Interval(start, end, label))
            tg.tiers[name] = intervals
        elif cls == "TextTier":
            n = self.count(("size",), "the number of points")
            points: list[Point] = []
            for _ in range(n):
                time, line = self.num(("number", "time"), "a point's time")
                mark, _ = self.string(("mark",), "a point's mark")
                if points and time < points[-1].time - _EPS:
                    raise FormatError(self.path, f"tier {name!r}: point at {time} is before the previous one",
                                      line=line)
                points.append(Point(time, mark))
            tg.point_tiers[name] = points
        else:
            raise FormatError(self.path, f"tier class {cls!r} is neither IntervalTier nor TextTier", line=cls_line)


def parse_textgrid(text: str, path: str | os.PathLike[str] | None = None) -> TextGrid:
    """Parse TextGrid ``text`` (either form); ``path`` only names the source in errors."""
    return _Parser(Path(path) if path is not None else Path("<input>"), text).parse()


def read_textgrid(path: str | os.PathLike[str]) -> TextGrid:
    """Read a Praat TextGrid (long or short text form; UTF-8 or UTF-16 with a BOM)."""
    path = Path(path)
    data = read_input(path, "file", limits.MAX_TEXT_BYTES)
    if data.startswith(b"ooBinaryFile"):
        raise FormatError(path, "binary TextGrids are not supported: save it from Praat as a text file", line=1)
    return _Parser(path, _decode(path, data)).parse()


def _num(x: float) -> str:
    """Shortest text that reads back as exactly ``x`` ("0", "0.25", "1e-05")."""
    s = repr(float(x))
    return s[:-2] if s.endswith(".0") else s


def _quote(s: str) -> str:
    return '"' + s.replace('"', '""') + '"'


def _tiled(intervals: list[Interval], xmin: float, xmax: float) -> list[Interval]:
    """The intervals with empty ones filling the gaps, so they tile [xmin, xmax]."""
    out: list[Interval] = []
    t = xmin
    for iv in intervals:
        if iv.start > t + _EPS:
            out.append(Interval(t, iv.start, ""))
        out.append(iv)
        t = iv.end
    if xmax > t + _EPS:
        out.append(Interval(t, xmax, ""))
    return out


def _check_for_writing(tg: TextGrid) -> None:
    for name, intervals in tg.tiers.items():
        prev = tg.xmin
        for i, iv in enumerate(intervals):
            if iv.end < iv.start or iv.start < prev - _EPS or iv.end > tg.xmax + _EPS:
                raise FactsError(
                    f"tier {name!r} interval {i + 1} ({iv.start}..{iv.end}) is out of order or outside "
                    f"{tg.xmin}..{tg.xmax}"
                )
            prev = iv.end
    if set(tg.tiers) & set(tg.point_tiers):
        raise FactsError(f"tier names used twice: {sorted(set(tg.tiers) & set(tg.point_tiers))}")


def format_textgrid(tg: TextGrid, short: bool = False) -> str:
    """The text of ``tg`` in Praat's long (default) or short form."""
    _check_for_writing(tg)
    tiers = [(n, "IntervalTier", _tiled(iv, tg.xmin, tg.xmax)) for n, iv in tg.tiers.items()]
    tiers += [(n, "TextTier", pts) for n, pts in tg.point_tiers.items()]
    out = ['File type = "ooTextFile"', 'Object class = "TextGrid"', ""]
    if short:
        out += [_num(tg.xmin), _num(tg.xmax), "<exists>" if tiers else "<absent>"]
        if tiers:
            out.append(str(len(tiers)))
        for name, cls, items in tiers:
            out += [_quote(cls), _quote(name), _num(tg.xmin), _num(tg.xmax), str(len(items))]
            for it in items:
                if cls == "IntervalTier":
                    out += [_num(it.start), _num(it.end), _quote(it.label)]
                else:
                    out += [_num(it.time), _quote(it.mark)]
        return "\n".join(out) + "\n"
    out += [f"xmin = {_num(tg.xmin)} ", f"xmax = {_num(tg.xmax)} "]
    if not tiers:
        out.append("tiers? <absent> ")
        return "\n".join(out) + "\n"
    out += ["tiers? <exists> ", f"size = {len(tiers)} ", "item []: "]
    for k, (name, cls, items) in enumerate(tiers, start=1):
        out += [
            f"    item [{k}]:",
            f"        class = {_quote(cls)} ",
            f"        name = {_quote(name)} ",
            f"        xmin = {_num(tg.xmin)} ",
            f"        xmax = {_num(tg.xmax)} ",
        ]
        if cls == "IntervalTier":
            out.append(f"        intervals: size = {len(items)} ")
            for j, it in enumerate(items, start=1):
                out += [
                    f"        intervals [{j}]:",
                    f"            xmin = {_num(it.start)} ",
                    f"            xmax = {_num(it.end)} ",
                    f"            text = {_quote(it.label)} ",
                ]
        else:
            out.append(f"        points: size = {len(items)} ")
            for j, it in enumerate(items, start=1):
                out += [
                    f"        points [{j}]:",
                    f"            number = {_num(it.time)} ",
                    f"            mark = {_quote(it.mark)} ",
                ]
    return "\n".join(out) + "\n"


def write_textgrid(
    path: str | os.PathLike[str], textgrid: TextGrid, short: bool = False, encoding: str = "utf-8"
) -> Path:
    """Write ``textgrid`` atomically in the long (default) or short form; return the path.

    ``encoding`` is ``"utf-8"`` (no byte-order mark, what aligners such as MFA read) or
    ``"utf-16"`` (with a byte-order mark, what Praat writes for non-ASCII text).
    """
    if encoding not in ("utf-8", "utf-16"):
        raise FactsError(f"TextGrid encoding must be utf-8 or utf-16, not {encoding!r}")
    path = Path(path)
    data = format_textgrid(textgrid, short=short).encode(encoding)
    with atomic_file(path) as tmp:
        tmp.write_bytes(data)
    return path


def describe(tg: TextGrid) -> list[str]:
    """One line per tier (kind, name, count) for reports such as ``facts info``."""
    lines = [f"TextGrid {tg.xmin:g}..{tg.xmax:g} s"]
    for name, ivs in tg.tiers.items():
        labelled = sum(1 for iv in ivs if iv.label.strip())
        lines.append(f"interval tier {name!r}: {len(ivs)} intervals ({labelled} labelled)")
    for name, pts in tg.point_tiers.items():
        lines.append(f"point tier {name!r}: {len(pts)} points")
    return lines

