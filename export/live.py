"""The live relay: Live Link Face packets in, style-transferred packets out, frame by frame.

:class:`Relay` is the engine without sockets. :meth:`Relay.process` takes one datagram and
returns the datagram to send on (or ``None``): it decodes the packet
(:mod:`facts.toolkit.livelink_udp`), feeds the model's controls through a streaming export
(:func:`~facts.export.backends.open_streaming`) with the GRU state of that subject carried
from its previous frame, writes the results back into those values only (head and eye
rotations and anything else the model does not own pass through untouched) and encodes the
packet again, subject name kept unless one is given. The style code comes from
:func:`facts.export.transfer.style_code` and the columns from
:func:`facts.export.transfer.model_columns`, as in ``facts transfer``, so a take relayed here
gives what ``facts transfer`` gives offline.

What a network does to a stream:

- a datagram that does not decode is counted as malformed and skipped;
- a frame whose time is not after the subject's last one (a duplicate or a late arrival) is
  counted as stale and dropped, unless it is more than ``reset_after`` seconds earlier (the
  source restarted its clock), which starts the subject afresh;
- a gap of more than ``reset_after`` seconds of frame time, or a change of frame rate,
  resets the subject's GRU state (and starts a new recorded segment);
- each subject has its own state; at most :data:`MAX_SUBJECTS` are kept (the least recently
  seen is forgotten first), so a flood of names cannot grow memory.

Frame rates: a stream at the model's rate goes frame for frame. A stream at an integer
fraction of it (30 Hz into a 60 Hz model, down to 1/:data:`MAX_FRAMES_PER_PACKET`) feeds,
per packet, the frames between the previous packet and this one by linear interpolation,
exactly the frames ``facts transfer``'s resampling makes, and sends the last. Any other rate
goes frame for frame at the stream's own rate, with a warning, since the network was trained
at its card's rate.

Runtime control (:meth:`Relay.command`): ``style axis=label[,...]``, ``from axis=label[,...]``,
``strength S``, ``status``. A new code is cross-faded from the current one over ``fade``
seconds of wall-clock time, so the face does not jump.

:class:`Recorder` keeps the accepted input and the output per subject and segment and writes
them as Live Link Face CSV takes. :func:`serve` runs a relay on a UDP socket (bounded by a
duration or a stop event); :func:`clip_packets` and :func:`send_take` play a take as packets.
Raises :class:`~facts.toolkit.errors.FactsError` for a model the relay cannot run, an address
that does not parse, a bad command (from :meth:`Relay.command`, reported and survived).
"""

from __future__ import annotations

import math
import queue
import re
import socket
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

from facts.toolkit.clip import Clip
from facts.toolkit.errors import FactsError
from facts.toolkit.format_livelinkface import BASE_KEY, TIMECODES_KEY
from facts.toolkit.formats import write_clip
from facts.toolkit.livelink_udp import MAX_NAME_BYTES, VALUE_NAMES, FacePacket, PacketError, decode, encode
from facts.toolkit.rigs import control_key
from facts.toolkit.timecode import parse_timecodes, timecodes_to_frames

from .backends import StreamingGenerator
from .transfer import model_columns, parse_style, style_code

MAX_SUBJECTS = 64
#: The most network frames fed per packet (a stream at 1/8 of the model's rate); slower streams go frame for frame.
MAX_FRAMES_PER_PACKET = 8
#: Processing times kept for the percentiles (the most recent ones).
TIMES_KEPT = 1 << 16
DEFAULT_LISTEN = ("127.0.0.1", 11111)


def parse_address(text: str, option: str, default_port: int | None = None) -> tuple[str, int]:
    """``HOST:PORT`` (or ``PORT``, meaning 127.0.0.1) -> ``(host, port)``."""
    host, sep, port = text.strip().rpartition(":")
    if not sep:
        host, port = "127.0.0.1", text.strip()
    try:
        number = int(port) if port else default_port
    except ValueError:
        number = None
    if number is None or not 0 <= number <= 65535 or not host:
        raise FactsError(f"{option} {text!r}: expected HOST:PORT, e.g. 127.0.0.1:11111")
    return host, number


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


@dataclass
class RelayStats:
    """Counters and recent processing times (seconds, decode to encode) of a relay."""

    received: int = 0
    sent: int = 0
    malformed: int = 0
    stale: int = 0
    resets: int = 0
    send_errors: int = 0
    times: np.ndarray = field(default_factory=lambda: np.zeros(TIMES_KEPT))
    n_times: int = 0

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
        """One status line: packets in/out, dropped, processing p50/p99 over the ``last`` packets
        (``None``: all kept)."""
        t = self.recent_times(last)
        timing = "processing p50 {:.2f} ms p99 {:.2f} ms".format(*np.percentile(t, [50, 99]) * 1e3) if len(t) \
            else "processing -"
        return (f"in {self.received}  out {self.sent}  dropped {self.malformed + self.stale} "
                f"(malformed {self.malformed}, stale {self.stale})  resets {self.resets}  {timing}")


@dataclass
class _Subject:
    state: np.ndarray
    last_time: float | None = None
    last_fps: float | None = None
    last_x: np.ndarray | None = None
    segment: int = 0
    warned_rate: bool = False


class Recorder:
    """The input and output of a live session, per subject and segment, written as Live Link Face CSV takes."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self._takes: dict[tuple[str, int], tuple[float, list[float], list[np.ndarray], list[np.ndarray]]] = {}

    def add(self, subject: str, segment: int, packet: FacePacket, out_values: np.ndarray) -> None:
        """Keep one relayed frame."""
        take = self._takes.setdefault((subject, segment), (packet.fps, [], [], []))
        take[1].append(packet.seconds)
        take[2].append(packet.values)
        take[3].append(out_values)

    def write(self) -> list[Path]:
        """Write ``<subject>-<segment>-in.csv`` and ``-out.csv`` for every take; the paths written."""
        written: list[Path] = []
        stems: set[str] = set()
        for (subject, segment), (fps, seconds, ins, outs) in sorted(self._takes.items()):
            safe = re.sub(r"[^A-Za-z0-9_.-]", "_", subject)
            # Names that differ only in characters a file name cannot hold still get files of their own.
            while f"{safe}-{segment:03d}" in stems:
                safe += "_"
            stem = f"{safe}-{segment:03d}"
            stems.add(stem)
            codes = tuple(_timecode(s) for s in seconds)
            extras = {TIMECODES_KEY: codes, BASE_KEY: 60}
            for tag, rows in (("in", ins), ("out", outs)):
                clip = Clip(np.stack(rows), VALUE_NAMES, fps, codes[0], None, dict(extras))
                written.append(write_clip(clip, self.folder / f"{stem}-{tag}.csv", format="livelinkface"))
        return written


def _timecode(seconds: float, base: int = 60) -> str:
    """``HH:MM:SS:FF.fff`` on a ``base`` fps timecode (Live Link Face's CSV stamps), wrapping at 24 h."""
    milli = int(round(seconds * base * 1000.0))
    frames, sub = divmod(milli, 1000)
    secs, ff = divmod(frames, base)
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
        reset_after: float = 0.5,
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
            sub = self._subjects[name] = _Subject(self.gen.zero_state())
        else:
            self._subjects.move_to_end(name)
        return sub

    def _reset(self, sub: _Subject) -> None:
        sub.state = self.gen.zero_state()
        sub.last_x = None
        sub.segment += 1
        self.stats.resets += 1

    def _frames(self, sub: _Subject, packet: FacePacket, name: str) -> np.ndarray:
        """The network's frames for this packet, ``[1, m, N]``; ``sub.last_x`` updated."""
        x = packet.values[self.columns].astype(np.float64)
        ratio = self.gen.generator.fps / packet.fps
        m = round(ratio)
        if not 1 <= m <= MAX_FRAMES_PER_PACKET or abs(ratio - m) > 1e-6:
            if not sub.warned_rate:
                sub.warned_rate = True
                self._warn(f"subject {name!r} streams at {packet.fps:g} fps, the model runs at "
                           f"{self.gen.generator.fps:g} fps: relaying frame for frame at the stream's rate")
            m = 1
        prev, sub.last_x = sub.last_x, x
        if prev is None or m == 1:
            return x.astype(np.float32)[None, None]
        # The frames offline resampling makes between two input frames (float64 like it).
        w = (np.arange(1, m + 1, dtype=np.float64) / m)[:, None]
        return (prev * (1.0 - w) + x * w).astype(np.float32)[None]

    def process(self, data: bytes, now: float | None = None) -> bytes | None:
        """One datagram in; the datagram to send on, or ``None`` when it was dropped."""
        t0 = time.perf_counter()
        now = time.monotonic() if now is None else now
        self.stats.received += 1
        try:
            packet = decode(data)
        except PacketError:
            self.stats.malformed += 1
            return None
        sub = self._subject(packet.subject)
        t = packet.seconds
        if sub.last_time is not None:
            dt = t - sub.last_time
            if -self.reset_after <= dt <= 0.0:
                self.stats.stale += 1
                return None
            if abs(dt) > self.reset_after or packet.fps != sub.last_fps:
                self._reset(sub)
        sub.last_time, sub.last_fps = t, packet.fps
        y, sub.state = self.gen.step(self._frames(sub, packet, packet.subject), self.fader.code(now), sub.state)
        values = packet.values.copy()
        values[self.columns] = y[0, -1]
        out = packet.replace(values=values, subject=self.subject or packet.subject)
        data_out = encode(out)
        self.stats.add_time(time.perf_counter() - t0)
        if self.recorder is not None:
            self.recorder.add(packet.subject, sub.segment, packet, values)
        return data_out


def open_socket(address: tuple[str, int], timeout: float = 0.05) -> socket.socket:
    """A UDP socket bound to ``address`` (port 0: any free port), with a receive timeout."""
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
    send: tuple[str, int],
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
    ``on_reply``, a status line to ``on_status`` every ``status_every`` seconds."""
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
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
                out.sendto(reply, send)
                relay.stats.sent += 1
            except OSError:
                relay.stats.send_errors += 1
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
    """A take as Live Link Face packets, one per frame, at the take's rate and frame times.

    The take needs the 52 ARKit shapes under any spelling; missing head and eye rotations
    are sent as 0. Frame times come from Live Link Face timecodes when the take has them,
    otherwise frame ``i`` is frame number ``i``.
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
        position = np.arange(clip.n_frames, dtype=np.float64)
    frames = np.floor(position + 1e-6)
    # float32, as the packet carries it, so a packet sent and received compares equal.
    subframes = np.clip(position - frames, 0.0, np.nextafter(np.float32(1), np.float32(0))).astype(np.float32)
    return [FacePacket(device_id, subject, int(f), float(s), num, den, v)
            for f, s, v in zip(frames, subframes, values)]


def send_take(
    packets: Iterable[FacePacket],
    send: tuple[str, int],
    fps: float,
    speed: float = 1.0,
    stop: threading.Event | None = None,
) -> int:
    """Send ``packets`` to ``send`` at ``fps`` times ``speed`` (``speed`` 0: as fast as possible);
    the number sent."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    interval = 0.0 if speed <= 0 else 1.0 / (fps * speed)
    start = time.perf_counter()
    n = 0
    try:
        for i, packet in enumerate(packets):
            if stop is not None and stop.is_set():
                break
            wait = start + i * interval - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            sock.sendto(encode(packet), send)
            n += 1
    finally:
        sock.close()
    return n
