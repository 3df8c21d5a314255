"""The Live Link Face app's UDP packet: decode and encode one face frame.

The app (and Unreal's Live Link Face source) sends one datagram per frame, packet version 6,
laid out as the public PyLiveLinkFace projects document it, all integers and floats
big-endian:

========================  =========================================================
``uint8``                 packet version (6)
``int32`` + UTF-8         device id (its byte length, then its bytes)
``int32`` + UTF-8         subject name
``int32``                 frame number, counted at the frame rate below
``float32``               sub-frame (0 <= sub-frame < 1)
``int32``, ``int32``      frame rate numerator and denominator (60/1, 30000/1001, ...)
``uint8``                 value count (61)
``float32`` x 61          the 52 ARKit blendshapes in ARKit's own order, then head yaw,
                          pitch, roll and left and right eye yaw, pitch, roll (radians)
========================  =========================================================

The value order (:data:`VALUE_NAMES`) is ARKit's (``JawLeft`` before ``JawRight``), not the
column order of the app's CSV takes. :func:`decode` checks everything a damaged or foreign
datagram can get wrong (length, version, string lengths and UTF-8, count, rate, sub-frame,
finite values) and raises :class:`PacketError` with the reason, and its kind in
:data:`REFUSALS` for counting; :func:`range_problem` says whether values a packet may carry
are physically possible (blendshapes in :data:`SHAPE_RANGE`, rotations within
:data:`ROTATION_LIMIT` radians); :func:`encode` writes a
:class:`FacePacket` back. ``decode(encode(p))`` gives ``p`` back exactly (the sub-frame and values travel as
float32).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from .arkit import ARKIT_52, LIVE_LINK_FACE_ROTATIONS
from .errors import FactsError

PACKET_VERSION = 6
VALUE_COUNT = 61
#: The 61 values of a packet, in order: ARKit's 52 (capitalised as the app names them), 9 rotations.
VALUE_NAMES: tuple[str, ...] = tuple(n[0].upper() + n[1:] for n in ARKIT_52) + LIVE_LINK_FACE_ROTATIONS
#: Longest device id or subject name accepted (the app's are tens of bytes; this bounds a damaged length).
MAX_NAME_BYTES = 1024

_INT = struct.Struct(">i")
_TIME = struct.Struct(">ifii")
_VALUES = struct.Struct(f">B{VALUE_COUNT}f")
_BE_FLOATS = np.dtype(">f4")


#: The kinds of :class:`PacketError`: a damaged or foreign datagram, a value count other than
#: 61, a frame rate or sub-frame out of range, a NaN or infinite value.
MALFORMED, WRONG_COUNT, BAD_TIME, NON_FINITE = "malformed", "wrong count", "bad frame time", "non-finite"
OUT_OF_RANGE = "out of range"
REFUSALS = (MALFORMED, WRONG_COUNT, BAD_TIME, NON_FINITE, OUT_OF_RANGE)
#: Blendshape values a capture can give (ARKit's are 0..1; a little either side is tolerated).
SHAPE_RANGE = (-0.5, 1.5)
#: Head and eye rotations are radians: nothing turns further than half a turn.
ROTATION_LIMIT = math.pi


class PacketError(FactsError):
    """A datagram that is not a well-formed Live Link Face packet; the message says why and
    ``kind`` (one of :data:`REFUSALS`) what sort of problem it is."""

    def __init__(self, message: str, kind: str = MALFORMED) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True, eq=False)
class FacePacket:
    """One decoded face frame. ``values`` is float32 ``[61]`` in :data:`VALUE_NAMES` order."""

    device_id: str
    subject: str
    frame: int
    subframe: float
    rate_numerator: int
    rate_denominator: int
    values: np.ndarray
    version: int = PACKET_VERSION

    @property
    def fps(self) -> float:
        """The frame rate the frame number counts (numerator / denominator)."""
        return self.rate_numerator / self.rate_denominator

    @property
    def seconds(self) -> float:
        """The frame time in seconds: ``(frame + subframe) / fps``."""
        return (self.frame + self.subframe) * self.rate_denominator / self.rate_numerator

    def replace(self, **changes: object) -> "FacePacket":
        """A copy with some fields changed."""
        fields = {k: getattr(self, k) for k in ("device_id", "subject", "frame", "subframe", "rate_numerator",
                                                "rate_denominator", "values", "version")}
        fields.update(changes)
        return FacePacket(**fields)


def _string(data: bytes, at: int, what: str) -> tuple[str, int]:
    if at + 4 > len(data):
        raise PacketError(f"truncated before the {what} length (byte {at})")
    (n,) = _INT.unpack_from(data, at)
    at += 4
    if not 0 <= n <= MAX_NAME_BYTES:
        raise PacketError(f"{what} length {n} out of range 0..{MAX_NAME_BYTES} (byte {at - 4})")
    if at + n > len(data):
        raise PacketError(f"truncated inside the {what} ({n} bytes from byte {at}, packet has {len(data)})")
    try:
        text = data[at:at + n].decode("utf-8")
    except UnicodeDecodeError:
        raise PacketError(f"{what} is not UTF-8 (byte {at})") from None
    return text, at + n


def decode(data: bytes) -> FacePacket:
    """Decode one datagram; :class:`PacketError` for anything malformed or truncated."""
    if not data:
        raise PacketError("empty packet")
    if data[0] != PACKET_VERSION:
        raise PacketError(f"packet version {data[0]}, expected {PACKET_VERSION}")
    device_id, at = _string(data, 1, "device id")
    subject, at = _string(data, at, "subject name")
    if not subject:
        raise PacketError("empty subject name")
    expected = at + _TIME.size + _VALUES.size
    if len(data) < at + _TIME.size + 1:
        raise PacketError(f"truncated in the frame time ({len(data)} bytes, expected {expected})")
    frame, subframe, num, den = _TIME.unpack_from(data, at)
    at += _TIME.size
    if data[at] != VALUE_COUNT:
        raise PacketError(f"value count {data[at]}, expected {VALUE_COUNT}", WRONG_COUNT)
    if len(data) != expected:
        raise PacketError(f"{len(data)} bytes, expected {expected} for {VALUE_COUNT} values")
    if num <= 0 or den <= 0:
        raise PacketError(f"frame rate {num}/{den} is not positive", BAD_TIME)
    if not (math.isfinite(subframe) and 0.0 <= subframe < 1.0):
        raise PacketError(f"sub-frame {subframe!r} outside 0..1", BAD_TIME)
    values = np.frombuffer(data, _BE_FLOATS, VALUE_COUNT, at + 1).astype(np.float32)
    if not np.isfinite(values).all():
        bad = int(np.argmax(~np.isfinite(values)))
        raise PacketError(f"value {VALUE_NAMES[bad]} is {float(values[bad])}", NON_FINITE)
    return FacePacket(device_id, subject, frame, float(subframe), num, den, values, data[0])


def range_problem(values: np.ndarray) -> str | None:
    """Why the 61 ``values`` cannot come from a face (the first value outside its range), or None."""
    lo, hi = SHAPE_RANGE
    shapes, rotations = values[:len(ARKIT_52)], values[len(ARKIT_52):]
    bad = np.flatnonzero((shapes < lo) | (shapes > hi))
    if bad.size:
        return f"{VALUE_NAMES[bad[0]]} is {shapes[bad[0]]:g}, outside {lo:g}..{hi:g}"
    bad = np.flatnonzero(np.abs(rotations) > ROTATION_LIMIT)
    if bad.size:
        i = len(ARKIT_52) + int(bad[0])
        return f"{VALUE_NAMES[i]} is {values[i]:g} rad, beyond half a turn (+-{ROTATION_LIMIT:.4f})"
    return None


def encode(packet: FacePacket) -> bytes:
    """The datagram for ``packet`` (``ValueError`` for a field that does not fit the format)."""
    values = np.asarray(packet.values, dtype=np.float32)
    if values.shape != (VALUE_COUNT,):
        raise ValueError(f"a packet carries {VALUE_COUNT} values, got shape {values.shape}")
    dev, subj = packet.device_id.encode("utf-8"), packet.subject.encode("utf-8")
    if max(len(dev), len(subj)) > MAX_NAME_BYTES:
        raise ValueError(f"device id and subject name must be at most {MAX_NAME_BYTES} bytes")
    return b"".join((
        bytes((packet.version,)), _INT.pack(len(dev)), dev, _INT.pack(len(subj)), subj,
        _TIME.pack(packet.frame, packet.subframe, packet.rate_numerator, packet.rate_denominator),
        bytes((VALUE_COUNT,)), values.astype(_BE_FLOATS).tobytes(),
    ))
