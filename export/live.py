"""The live relay: Live Link Face packets in, style-transferred packets out, frame by frame.

:class:`Relay` is the engine without sockets. :meth:`Relay.process` takes one datagram and
returns the datagram to send on (or ``None``): it decodes the packet
(:mod:`facts.toolkit.livelink_udp`), feeds the model's controls through a streaming export
(:func:`~facts.export.backends.open_streaming`) with the GRU state of that subject carried
from its previous frame, writes the results back into those values only (head and eye
rotations and anything else the model does not own pass through untouched) and encodes the
packet again, subject name kept unless one is given. The style code comes from
:func:`facts.export.transfer.style_code` and the columns from
:func:`facts.export.transfer.model_columns`, as in ``facts transfer``.

Time follows :mod:`facts.toolkit.frame_grid`, the model ``facts transfer`` follows offline:
each packet's frame time (frame number and sub-frame at its rate) is placed on the model's
nearest frame, the frames in between (dropped frames, a 30 Hz phone, whether it says 30/1 or
numbers 60/1 frames in twos) are fed linear between the packets, and the packet's output is
the network's output on its own frame. So a stream gives what ``facts transfer`` gives for
the same take, a drifting clock included, and a ``--record``ed session redone offline gives
its ``-out.csv``. A stream more than 1% faster than the model goes one frame per packet,
with a warning once it runs behind its timecodes.

What a network does to a stream (every refusal counted by its kind, :data:`REFUSALS`):

- a datagram that does not decode is refused as malformed, a wrong value count, a bad frame
  time or a non-finite value; one whose blendshapes or rotations no face can make
  (:func:`~facts.toolkit.livelink_udp.range_problem`) as out of range: it is not sent on;
- a frame whose time is not after the subject's last one (a duplicate or a late arrival) is
  refused as stale, unless it is more than ``reset_after`` seconds earlier (the source
  restarted its clock), which starts the subject afresh;
- a gap of more than ``reset_after`` seconds of frame time, or a change of frame rate,
  resets the subject's GRU state (and starts a new recorded segment);
- each subject has its own state; at most :data:`MAX_SUBJECTS` are kept (the least recently
  seen is forgotten first), so a flood of names cannot grow memory.

Runtime control (:meth:`Relay.command`): ``style axis=label[,...]``, ``from axis=label[,...]``,
``strength S``, ``status``. A new code is cross-faded from the current one over ``fade``
seconds of wall-clock time, so the face does not jump.

:class:`Recorder` keeps the accepted input and the output per subject and segment, within
:data:`MAX_RECORDED_TAKES` takes and :data:`MAX_RECORDED_FRAMES` frames, and writes them as
Live Link Face CSV takes under bounded, unique file names with a ``recording.json`` (schema
:data:`RECORDING_SCHEMA`) mapping each subject to its files. :func:`serve` runs a relay on a
UDP socket (bounded by a duration or a stop event); :func:`clip_packets` and
:func:`send_take` play a take as packets, paced by their frame times.
:func:`resolve_address` and :func:`open_sender` check an address when a session starts.
Raises :class:`~facts.toolkit.errors.FactsError` for a model the relay cannot run, an address
that does not parse, resolve or route, a bad command (from :meth:`Relay.command`, reported and
survived).
"""

from __future__ import annotations

import hashlib
import ipaddress
import json
import math
import queue
import re
import socket
import threading
import time
from collections import Counter, OrderedDict
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

from facts.toolkit.atomic import atomic_file
from facts.toolkit.clip import Clip
from facts.toolkit.errors import FactsError
from facts.toolkit.format_livelinkface import BASE_KEY, TIMECODES_KEY
from facts.toolkit.formats import write_clip
from facts.toolkit.frame_grid import DEFAULT_RESET_AFTER, STALE, START, FrameClock, between, to_ticks
from facts.toolkit.livelink_udp import (
    MAX_NAME_BYTES,
    OUT_OF_RANGE,
    VALUE_NAMES,
    FacePacket,
    PacketError,
    decode,
    encode,
    range_problem,
)
from facts.toolkit.livelink_udp import REFUSALS as PACKET_REFUSALS
from facts.toolkit.rigs import control_key
from facts.toolkit.timecode import parse_timecodes, timecodes_to_frames

from .backends import StreamingGenerator
from .transfer import model_columns, parse_style, style_code

MAX_SUBJECTS = 64
#: Processing times kept for the percentiles (the most recent ones).
TIMES_KEPT = 1 << 16
DEFAULT_LISTEN = ("127.0.0.1", 11111)
#: What the relay refuses, in the order the status line counts them.
REFUSALS = (*PACKET_REFUSALS, STALE)
#: Seconds a stream may run behind its timecodes (faster than the model) before the relay says so.
LAG_WARNING = 0.1
#: A recording keeps at most this many takes (subject and segment) ...
MAX_RECORDED_TAKES = 256
#: ... and this many frames in all (an hour at 60 fps, about 110 MB of input and output).
MAX_RECORDED_FRAMES = 216_000
RECORDING_SCHEMA = "facts.live-recording"
RECORDING_VERSION = 1
RECORDING_INDEX = "recording.json"
#: Characters of a subject name kept in its file names (a hash tells apart names cut or cleaned).
NAME_CHARS = 40

_HOSTNAME = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,62})(?:\.[A-Za-z0-9-]{1,63})*\.?")


def parse_address(text: str, option: str) -> tuple[str, int]:
    """``HOST:PORT`` (or ``PORT``, meaning 127.0.0.1) -> ``(host, port)``, strictly: the port is
    digits, a numeric host a full IPv4 address (``0`` is not ``0.0.0.0``), any other a host name."""
    host, sep, port = text.strip().rpartition(":")
    if not sep:
        host, port = "127.0.0.1", text.strip()
    if not re.fullmatch(r"[0-9]{1,5}", port) or int(port) > 65535 or not host:
        raise FactsError(f"{option} {text!r}: expected HOST:PORT, e.g. 127.0.0.1:11111")
    if re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise FactsError(f"{option} {text!r}: {host!r} is not an IPv4 address; write it in full, e.g. 127.0.0.1 "
                             "(this machine) or 0.0.0.0 (every interface)") from None
    elif not _HOSTNAME.fullmatch(host) or len(host) > 253:
        raise FactsError(f"{option} {text!r}: {host!r} is not a host name or an IPv4 address")
    return host, int(port)


@dataclass(frozen=True)
class Address:
    """A checked UDP address: the ``host`` as given, the IPv4 address it resolved to, the port."""

    host: str
    ip: str
    port: int

    @property
    def pair(self) -> tuple[str, int]:
        """``(ip, port)``, as sockets take it."""
        return self.ip, self.port

    def __str__(self) -> str:
        where = self.ip if self.host == self.ip else f"{self.host} ({self.ip})"
        return f"{where}:{self.port}"


def resolve_address(text: str, option: str, sending: bool) -> Address:
    """Parse (:func:`parse_address`) and resolve ``text``; ``sending`` refuses port 0."""
    host, port = parse_address(text, option)
    if sending and port == 0:
        raise FactsError(f"{option} {text!r}: port 0 cannot be sent to; give the port the receiver listens on "
                         "(Unreal's Live Link Face listener: 11111)")
    try:
        infos = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as e:
        reason = getattr(e, "strerror", None) or str(e)
        raise FactsError(f"{option} {text!r}: cannot resolve the host {host!r} ({reason})") from None
    return Address(host, infos[0][4][0], port)


def open_sender(address: Address | tuple[str, int], option: str = "--send") -> socket.socket:
    """A UDP socket connected to ``address``: a host no route leads to is an error now, and a
    receiver's "port unreachable" replies are reported by later sends."""
    pair = address.pair if isinstance(address, Address) else address
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.connect(pair)
    except OSError as e:
        sock.close()
        raise FactsError(f"{option} {address if isinstance(address, Address) else f'{pair[0]}:{pair[1]}'}: "
                         f"cannot send there ({e.strerror or e})") from None
    return sock


def packet_columns(gen: StreamingGenerator) -> list[int]:
    """Index in a packet's 61 values of each of the model's controls; a clear error if any is not there."""
    probe = Clip(np.zeros((1, len(VALUE_NAMES)), np.float32), VALUE_NAMES, gen.generator.fps,
                 source=Path("Live Link Face packet"))
    try:
        return model_columns(probe, gen.generator)
    except FactsError:
        keys = {control_key(n) for n in VALUE_NAMES}
        odd = [c for c in gen.generator.controls if control_key(c) not in keys]
        shown = ", ".join(odd[:6]) + (f" ... ({len(odd)} in all)" if len(odd) > 6 else "")
        raise FactsError(f"{gen.generator.source}: the model's controls are not ARKit blendshapes ({shown}); "
                         "facts live relays Live Link Face, which sends ARKit-52") from None


class Fader:
    """A style code that cross-fades linearly to each new code over ``fade`` seconds."""

    def __init__(self, code: np.ndarray, fade: float) -> None:
        self.fade = max(0.0, float(fade))
        self._from = self._to = np.asarray(code, np.float32)[None]
        self._t0 = -math.inf

    def set(self, code: np.ndarray, now: float) -> None:
        """Start fading from the code at ``now`` to ``code``."""
        self._from = self.code(now)
        self._to = np.asarray(code, np.float32)[None]
        self._t0 = now

    def code(self, now: float) -> np.ndarray:
        """The code ``[1, C]`` at wall-clock time ``now``."""
        if self.fade <= 0.0 or now >= self._t0 + self.fade:
            return self._to
        a = max(0.0, (now - self._t0) / self.fade)
        return (self._from + (self._to - self._from) * a).astype(np.float32)


def send_error_reason(error: OSError) -> str:
    """Why a send failed, in words (a connected UDP socket hears "port unreachable" replies)."""
    if isinstance(error, ConnectionRefusedError):
        return "nobody listening there (port unreachable)"
    return error.strerror or type(error).__name__


@dataclass
class RelayStats:
    """Counters and recent processing times (seconds, decode to encode) of a relay.

    ``refused`` counts the packets not sent on by kind (:data:`REFUSALS`), with the first
    reason of each kind in ``first_refusal``; ``send_errors`` counts failed sends by reason.
    """

    received: int = 0
    sent: int = 0
    resets: int = 0
    refused: Counter = field(default_factory=Counter)
    first_refusal: dict[str, str] = field(default_factory=dict)
    send_errors: Counter = field(default_factory=Counter)
    times: np.ndarray = field(default_factory=lambda: np.zeros(TIMES_KEPT))
    n_times: int = 0

    @property
    def malformed(self) -> int:
        """Datagrams refused as malformed (not a Live Link Face packet at all)."""
        return self.refused["malformed"]

    @property
    def stale(self) -> int:
        """Frames refused as stale (not after the subject's last one)."""
        return self.refused[STALE]

    def refuse(self, kind: str, why: str) -> None:
        """Count one refused packet of ``kind``; the first ``why`` of each kind is kept."""
        self.refused[kind] += 1
        self.first_refusal.setdefault(kind, why)

    def send_failed(self, error: OSError) -> None:
        """Count one failed send, by reason."""
        self.send_errors[send_error_reason(error)] += 1

    def add_time(self, seconds: float) -> None:
        """Record one packet's processing time (the oldest kept is overwritten once full)."""
        self.times[self.n_times % len(self.times)] = seconds
        self.n_times += 1

    def recent_times(self, last: int | None = None) -> np.ndarray:
        """The ``last`` (default: all) processing times kept, in seconds, oldest first."""
        size = len(self.times)
        kept = min(self.n_times, size)
        if self.n_times <= size:
            ordered = self.times[:kept]
        else:
            end = self.n_times % size
            ordered = np.concatenate((self.times[end:], self.times[:end]))
        return ordered[kept - min(kept, kept if last is None else last):]

    def line(self, last: int | None = 1000) -> str:
        """One status line: packets in/out, refused by kind, resets, failed sends, processing
        p50/p99 over the ``last`` packets (``None``: all kept)."""
        t = self.recent_times(last)
        timing = "processing p50 {:.2f} ms p99 {:.2f} ms".format(*np.percentile(t, [50, 99]) * 1e3) if len(t) \
            else "processing -"
        total = sum(self.refused.values())
        kinds = ", ".join(f"{k} {self.refused[k]}" for k in REFUSALS if self.refused[k])
        failed = sum(self.send_errors.values())
        return (f"in {self.received}  out {self.sent}  refused {total}{f' ({kinds})' if kinds else ''}  "
                f"resets {self.resets}{f'  send errors {failed}' if failed else ''}  {timing}")

    def reasons(self) -> list[str]:
        """One line per kind of refusal (with its first reason) and per kind of failed send."""
        lines = [f"refused {self.refused[k]} {k} packet{'s' if self.refused[k] != 1 else ''} (first: "
                 f"{self.first_refusal[k]})" for k in REFUSALS if self.refused[k]]
        lines += [f"{n} send{'s' if n != 1 else ''} failed: {why}" for why, n in self.send_errors.items()]
        return lines


@dataclass
class _Subject:
    clock: FrameClock
    state: np.ndarray
    rate: tuple[int, int] | None = None
    last_x: np.ndarray | None = None
    warned_lag: bool = False


class _Take:
    """One recorded take: frame times (ticks) and input and output values, in growing arrays."""

    def __init__(self, fps: float) -> None:
        self.fps = fps
        self.n = 0
        self.ticks = np.empty(16, np.int64)
        self.ins = np.empty((16, len(VALUE_NAMES)), np.float32)
        self.outs = np.empty((16, len(VALUE_NAMES)), np.float32)

    def append(self, tick: int, values_in: np.ndarray, values_out: np.ndarray) -> None:
        if self.n == len(self.ticks):
            self.ticks = np.resize(self.ticks, 2 * self.n)
            self.ins = np.resize(self.ins, (2 * self.n, len(VALUE_NAMES)))
            self.outs = np.resize(self.outs, (2 * self.n, len(VALUE_NAMES)))
        self.ticks[self.n] = tick
        self.ins[self.n] = values_in
        self.outs[self.n] = values_out
        self.n += 1


def file_stem(subject: str) -> str:
    """A file-name stem for ``subject``: its safe characters, at most :data:`NAME_CHARS` of them,
    and, when anything was changed or cut, 8 hex digits of its hash so names stay apart."""
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", subject).lstrip(".")[:NAME_CHARS] or "subject"
    if safe == subject:
        return safe
    return f"{safe}-{hashlib.sha256(subject.encode('utf-8')).hexdigest()[:8]}"


class Recorder:
    """The input and output of a live session, per subject and segment, written as Live Link
    Face CSV takes (see the module doc). ``warn`` hears, once, that a limit was reached."""

    def __init__(self, folder: Path, max_takes: int = MAX_RECORDED_TAKES, max_frames: int = MAX_RECORDED_FRAMES,
                 warn: Callable[[str], None] | None = None) -> None:
        self.folder = Path(folder)
        self.max_takes, self.max_frames = max_takes, max_frames
        self._warn = warn or (lambda _msg: None)
        self._takes: dict[tuple[str, int], _Take] = {}
        self._current: dict[str, tuple[str, int] | None] = {}
        self._segments: dict[str, int] = {}
        self.frames = 0
        self.frames_left_out = 0
        self.takes_left_out = 0
        self._frames_full = False
        self.failures: list[str] = []

    def add(self, subject: str, start: bool, tick: int, fps: float, values_in: np.ndarray,
            values_out: np.ndarray) -> None:
        """Keep one relayed frame; ``start`` begins a new segment of ``subject``."""
        key = self._current.get(subject)
        if start:
            key = None
            if len(self._takes) < self.max_takes:
                segment = self._segments.get(subject, 0)
                self._segments[subject] = segment + 1
                key = (subject, segment)
                self._takes[key] = _Take(fps)
            else:
                if not self.takes_left_out:
                    self._warn(f"recording: {self.max_takes} takes kept, the most one session records; "
                               "later subjects and segments are relayed but not recorded")
                self.takes_left_out += 1
            if key is not None or subject in self._current:
                self._current[subject] = key
        if key is None or self.frames >= self.max_frames:
            if key is not None and not self._frames_full:
                self._frames_full = True
                self._warn(f"recording: {self.max_frames} frames kept, the most one session records; "
                           "later frames are relayed but not recorded")
            self.frames_left_out += 1
            return
        self._takes[key].append(tick, values_in, values_out)
        self.frames += 1

    def left_out_line(self) -> str | None:
        """One line on what was relayed but not recorded, or None when everything was."""
        if not (self.frames_left_out or self.takes_left_out):
            return None
        return (f"not recorded: {self.frames_left_out} frames ({self.takes_left_out} takes beyond the "
                f"{self.max_takes}-take limit; at most {self.max_frames} frames in all)")

    def write(self) -> list[Path]:
        """Write ``<stem>-<segment>-in.csv`` and ``-out.csv`` for every take and the index
        ``recording.json``; the takes' paths. A take that cannot be written is skipped and
        named in ``failures``; the others are still written."""
        stems: dict[str, str] = {}
        used: set[str] = set()
        written: list[Path] = []
        index = []
        for (subject, segment), take in sorted(self._takes.items()):
            if take.n == 0:
                continue
            if subject not in stems:
                stem, k = file_stem(subject), 1
                while stem in used:
                    k += 1
                    stem = f"{file_stem(subject)}-{k}"
                stems[subject] = stem
                used.add(stem)
            codes = tuple(_timecode(t) for t in take.ticks[:take.n].tolist())
            extras = {TIMECODES_KEY: codes, BASE_KEY: 60}
            files = {}
            try:
                for tag, rows in (("in", take.ins), ("out", take.outs)):
                    clip = Clip(rows[:take.n], VALUE_NAMES, take.fps, codes[0], None, dict(extras))
                    path = write_clip(clip, self.folder / f"{stems[subject]}-{segment:03d}-{tag}.csv",
                                      format="livelinkface")
                    written.append(path)
                    files[tag] = path.name
            except FactsError as e:
                self.failures.append(f"subject {subject!r} segment {segment}: {e}")
                continue
            index.append({"subject": subject, "segment": segment, "frames": take.n, "fps": take.fps, **files})
        record = {"schema": RECORDING_SCHEMA, "version": RECORDING_VERSION, "takes": index,
                  "not_recorded": {"frames": self.frames_left_out, "takes": self.takes_left_out}}
        if index or self.frames_left_out:
            with atomic_file(self.folder / RECORDING_INDEX) as tmp:
                tmp.write_text(json.dumps(record, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
        return written


def _timecode(tick: int) -> str:
    """``HH:MM:SS:FF.fff`` on Live Link Face's 60 fps timecode of a time in ticks (1/60000 s,
    a thousandth of a timecode frame), wrapping at 24 h."""
    frames, sub = divmod(tick, 1000)
    secs, ff = divmod(frames, 60)
    return f"{secs // 3600 % 24:02d}:{secs // 60 % 60:02d}:{secs % 60:02d}:{ff:02d}.{sub:03d}"


class Relay:
    """Style transfer of Live Link Face packets with per-subject GRU state (see the module doc)."""

    def __init__(
        self,
        gen: StreamingGenerator,
        target: Mapping[str, str],
        source: Mapping[str, str] | None = None,
        strength: float = 1.0,
        *,
        subject: str | None = None,
        fade: float = 0.5,
        reset_after: float = DEFAULT_RESET_AFTER,
        recorder: Recorder | None = None,
        warn: Callable[[str], None] | None = None,
    ) -> None:
        self.gen = gen
        self.columns = np.asarray(packet_columns(gen))
        self.target = dict(target)
        self.source = dict(source) if source else None
        self.strength = float(strength)
        self.fader = Fader(style_code(gen.generator, self.target, self.source, self.strength), fade)
        if subject is not None and not 0 < len(subject.encode("utf-8")) <= MAX_NAME_BYTES:
            raise FactsError(f"--subject must be 1 to {MAX_NAME_BYTES} bytes of UTF-8")
        self.subject = subject
        self.reset_after = float(reset_after)
        FrameClock(gen.generator.fps, self.reset_after)  # refuses a reset_after out of range now
        self.recorder = recorder
        self.stats = RelayStats()
        self._warn = warn or (lambda _msg: None)
        self._subjects: OrderedDict[str, _Subject] = OrderedDict()

    def style_text(self) -> str:
        """The current target, source and strength, as the options would give them."""
        text = "style " + ",".join(f"{k}={v}" for k, v in self.target.items())
        if self.source:
            text += " from " + ",".join(f"{k}={v}" for k, v in self.source.items())
        return text + f" strength {self.strength:g}"

    def command(self, line: str, now: float | None = None) -> str:
        """Apply one control line (``style ...``, ``from ...``, ``strength S``, ``status``); the reply.

        Raises :class:`FactsError` for a line it does not understand or a style the model lacks;
        the relay's style is then unchanged.
        """
        now = time.monotonic() if now is None else now
        word, _, rest = line.strip().partition(" ")
        rest = rest.strip()
        target, source, strength = dict(self.target), self.source, self.strength
        if word == "style":
            target.update(parse_style(rest, "style"))
        elif word == "from":
            source = {**(source or {}), **parse_style(rest, "from")}
        elif word == "strength":
            try:
                strength = float(rest)
            except ValueError:
                raise FactsError(f"strength {rest!r}: expected a number between 0 and 1") from None
        elif word == "status":
            return f"{self.stats.line()}  {self.style_text()}"
        else:
            raise FactsError(f"unknown command {line.strip()!r}; use: style axis=label, from axis=label, "
                             "strength S, status, quit")
        code = style_code(self.gen.generator, target, source, strength)
        self.target, self.source, self.strength = target, source, strength
        self.fader.set(code, now)
        return f"fading to {self.style_text()} over {self.fader.fade:g} s"

    def _subject(self, name: str) -> _Subject:
        sub = self._subjects.get(name)
        if sub is None:
            if len(self._subjects) >= MAX_SUBJECTS:
                self._subjects.popitem(last=False)
            sub = self._subjects[name] = _Subject(FrameClock(self.gen.generator.fps, self.reset_after),
                                                  self.gen.zero_state())
        else:
            self._subjects.move_to_end(name)
        return sub

    def process(self, data: bytes, now: float | None = None) -> bytes | None:
        """One datagram in; the datagram to send on, or ``None`` when it was refused."""
        t0 = time.perf_counter()
        now = time.monotonic() if now is None else now
        self.stats.received += 1
        try:
            packet = decode(data)
        except PacketError as e:
            self.stats.refuse(e.kind, str(e))
            return None
        problem = range_problem(packet.values)
        if problem is not None:
            self.stats.refuse(OUT_OF_RANGE, f"subject {packet.subject!r}: {problem}")
            return None
        sub = self._subject(packet.subject)
        rate = (packet.rate_numerator, packet.rate_denominator)
        if rate != sub.rate:
            sub.clock.restart()
            sub.rate = rate
        tick = to_ticks(packet.seconds)
        kind, steps = sub.clock.place(tick)
        if kind == STALE:
            self.stats.refuse(STALE, f"subject {packet.subject!r}: frame time {packet.seconds:.4f} s is not after "
                              "the last one")
            return None
        if kind == START:
            self.stats.resets += sub.clock.segments > 1
            sub.state, sub.last_x = self.gen.zero_state(), None
        x = packet.values[self.columns].astype(np.float64)
        frames = between(sub.last_x, x, steps)
        sub.last_x = x
        if not sub.warned_lag and sub.clock.lag > LAG_WARNING:
            sub.warned_lag = True
            self._warn(f"subject {packet.subject!r} streams faster than the model's {self.gen.generator.fps:g} fps: "
                       f"one frame per packet, running {sub.clock.lag:.2f} s behind its timecodes (facts transfer "
                       "resamples a take more than 1% faster than the model)")
        y, sub.state = self.gen.step(frames[None], self.fader.code(now), sub.state)
        values = packet.values.copy()
        values[self.columns] = y[0, -1]
        out = packet.replace(values=values, subject=self.subject or packet.subject)
        data_out = encode(out)
        self.stats.add_time(time.perf_counter() - t0)
        if self.recorder is not None:
            self.recorder.add(packet.subject, kind == START, tick, packet.fps, packet.values, values)
        return data_out


def open_socket(address: tuple[str, int], timeout: float = 0.05) -> socket.socket:
    """A UDP socket bound to ``address`` (port 0: any free port; ``getsockname()`` says which),
    with a receive timeout."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.bind(address)
    except OSError as e:
        sock.close()
        raise FactsError(f"cannot listen on {address[0]}:{address[1]}: {e.strerror or e}") from None
    sock.settimeout(timeout)
    return sock


def serve(
    relay: Relay,
    sock: socket.socket,
    send: tuple[str, int] | Address,
    *,
    duration: float | None = None,
    stop: threading.Event | None = None,
    commands: "queue.Queue[str] | None" = None,
    on_reply: Callable[[str], None] | None = None,
    on_status: Callable[[str], None] | None = None,
    status_every: float = 1.0,
) -> RelayStats:
    """Relay packets from ``sock`` to ``send`` until ``duration`` seconds pass, ``stop`` is set or
    a ``quit`` command arrives. ``commands`` are control lines; their replies and errors go to
    ``on_reply``, a status line to ``on_status`` every ``status_every`` seconds. Failed sends
    (nobody listening yet) are counted by reason and the relay goes on."""
    out = open_sender(send)
    start = last_status = time.monotonic()
    try:
        while not (stop is not None and stop.is_set()):
            now = time.monotonic()
            if duration is not None and now - start >= duration:
                break
            if commands is not None and _run_commands(relay, commands, on_reply, now):
                break
            if on_status is not None and now - last_status >= status_every:
                last_status = now
                on_status(relay.stats.line())
            try:
                data = sock.recv(65536)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                # A port-unreachable report from an earlier send on some systems; nothing to relay.
                continue
            reply = relay.process(data)
            if reply is None:
                continue
            try:
                out.send(reply)
                relay.stats.sent += 1
            except OSError as e:
                relay.stats.send_failed(e)
    finally:
        out.close()
    return relay.stats


def _run_commands(relay: Relay, commands: "queue.Queue[str]", on_reply: Callable[[str], None] | None,
                  now: float) -> bool:
    """Apply waiting control lines; True when one was ``quit``."""
    while True:
        try:
            line = commands.get_nowait()
        except queue.Empty:
            return False
        if line.strip() in ("quit", "exit"):
            return True
        if not line.strip():
            continue
        try:
            reply = relay.command(line, now)
        except FactsError as e:
            reply = f"error: {e}"
        if on_reply is not None:
            on_reply(reply)


def _rate_fraction(fps: float) -> tuple[int, int]:
    """A frame rate as Live Link's numerator/denominator (29.97 -> 30000/1001)."""
    for den in (1, 1001):
        num = fps * den
        if abs(num - round(num)) < 1e-3 * den:
            return round(num), den
    f = Fraction(fps).limit_denominator(1001)
    return f.numerator, f.denominator


def clip_packets(clip: Clip, subject: str, device_id: str = "facts-replay") -> list[FacePacket]:
    """A take as Live Link Face packets, one per row, at the take's rate and its rows' times.

    The take needs the 52 ARKit shapes under any spelling; missing head and eye rotations
    are sent as 0. Frame times come from Live Link Face timecodes when the take has them
    (dropped frames and a drifting clock included), otherwise from its rows' times
    (:meth:`Clip.row_times`: a time column, or ``i / fps``).
    """
    keyed: dict[str, int] = {}
    for i, n in enumerate(clip.names):
        keyed.setdefault(control_key(n), i)
    cols = [keyed.get(control_key(n)) for n in VALUE_NAMES]
    missing = [n for n, c in zip(VALUE_NAMES[:52], cols[:52]) if c is None]
    if missing:
        raise FactsError(f"{clip.source or '<clip>'}: not an ARKit take: {len(missing)} shapes missing "
                         f"({', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''})")
    values = np.zeros((clip.n_frames, len(VALUE_NAMES)), np.float32)
    for j, c in enumerate(cols):
        if c is not None:
            values[:, j] = clip.values[:, c]
    num, den = _rate_fraction(clip.fps)
    codes = clip.extras.get(TIMECODES_KEY)
    if codes is not None and len(codes) == clip.n_frames:
        base = int(clip.extras.get(BASE_KEY, 60))
        position = timecodes_to_frames(parse_timecodes(codes), base) / base * num / den
    else:
        position = clip.row_times() * num / den
    frames = np.floor(position + 1e-6)
    # float32, as the packet carries it, so a packet sent and received compares equal.
    subframes = np.clip(position - frames, 0.0, np.nextafter(np.float32(1), np.float32(0))).astype(np.float32)
    return [FacePacket(device_id, subject, int(f), float(s), num, den, v)
            for f, s, v in zip(frames, subframes, values)]


def send_take(
    packets: Iterable[FacePacket],
    send: tuple[str, int] | Address,
    speed: float = 1.0,
    stop: threading.Event | None = None,
    errors: Counter | None = None,
) -> int:
    """Send ``packets`` to ``send`` paced by their frame times over ``speed`` (0: as fast as
    possible); the number sent. Failed sends are counted by reason in ``errors``."""
    sock = open_sender(send)
    start = time.perf_counter()
    first: float | None = None
    n = 0
    try:
        for packet in packets:
            if stop is not None and stop.is_set():
                break
            first = packet.seconds if first is None else first
            if speed > 0:
                wait = start + (packet.seconds - first) / speed - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
            try:
                sock.send(encode(packet))
                n += 1
            except OSError as e:
                if errors is not None:
                    errors[send_error_reason(e)] += 1
    finally:
        sock.close()
    return n
