"""The Live Link Face UDP packet codec: the documented byte layout, round trips, and damage."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facts.toolkit.livelink_udp import VALUE_NAMES, FacePacket, PacketError, decode, encode


def _by_hand(device: bytes, subject: bytes, frame: int, sub: float, num: int, den: int, values) -> bytes:
    """The layout PyLiveLinkFace documents, written independently of the codec."""
    return (b"\x06" + struct.pack(">i", len(device)) + device + struct.pack(">i", len(subject)) + subject
            + struct.pack(">ifii", frame, sub, num, den) + b"\x3d" + struct.pack(">61f", *values))


def _packet(seed: int = 0, subject: str = "iPhone") -> FacePacket:
    values = np.random.default_rng(seed).uniform(0, 1, 61).astype(np.float32)
    return FacePacket("$4E1C-device", subject, 2_691_883, 0.5, 60, 1, values)


def test_decodes_the_documented_layout():
    values = [i / 100 for i in range(61)]
    data = _by_hand(b"$7D3A", b"Face", 1234, 0.25, 60, 1, values)
    p = decode(data)
    assert (p.version, p.device_id, p.subject, p.frame, p.subframe) == (6, "$7D3A", "Face", 1234, 0.25)
    assert (p.rate_numerator, p.rate_denominator, p.fps) == (60, 1, 60.0)
    assert p.seconds == pytest.approx(1234.25 / 60)
    np.testing.assert_allclose(p.values, values, rtol=1e-7)
    # ARKit's own order: JawLeft before JawRight (the app's CSV has them the other way round).
    assert VALUE_NAMES[14:18] == ("JawForward", "JawLeft", "JawRight", "JawOpen")
    assert VALUE_NAMES[52:55] == ("HeadYaw", "HeadPitch", "HeadRoll") and len(VALUE_NAMES) == 61
    assert encode(p) == data


_names = st.text(st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=40)


@settings(max_examples=150, deadline=None)
@given(device=st.text(max_size=40), subject=_names, frame=st.integers(-2**31, 2**31 - 1),
       sub=st.floats(0, 1, exclude_max=True, width=32), num=st.integers(1, 2**31 - 1),
       den=st.integers(1, 2**31 - 1),
       values=st.lists(st.floats(allow_nan=False, allow_infinity=False, width=32), min_size=61, max_size=61))
def test_round_trip(device, subject, frame, sub, num, den, values):
    p = FacePacket(device, subject, frame, sub, num, den, np.array(values, np.float32))
    q = decode(encode(p))
    assert (q.device_id, q.subject, q.frame, q.subframe, q.rate_numerator, q.rate_denominator) == \
        (device, subject, frame, sub, num, den)
    np.testing.assert_array_equal(q.values, p.values)


def test_every_truncation_and_extension_is_refused():
    data = encode(_packet())
    for n in range(len(data)):
        with pytest.raises(PacketError):
            decode(data[:n])
    with pytest.raises(PacketError, match="expected"):
        decode(data + b"\x00")


@pytest.mark.parametrize("damage, reason", [
    (lambda d: b"\x05" + d[1:], "version 5"),
    (lambda d: d[:1] + struct.pack(">i", 10**6) + d[5:], "length"),
    (lambda d: d[:1] + struct.pack(">i", -1) + d[5:], "length"),
])
def test_damaged_headers(damage, reason):
    with pytest.raises(PacketError, match=reason):
        decode(damage(encode(_packet())))


def test_bad_fields_are_refused():
    p = _packet()
    bad_values = p.values.copy()
    bad_values[53] = np.nan
    cases = [
        (p.replace(values=bad_values), "HeadPitch"),
        (p.replace(rate_numerator=0), "frame rate"),
        (p.replace(subframe=1.5), "sub-frame"),
        (p.replace(subject=""), "empty subject"),
    ]
    for packet, reason in cases:
        with pytest.raises(PacketError, match=reason):
            decode(encode(packet))
    data = bytearray(encode(p))
    data[len(data) - 61 * 4 - 1] = 52
    with pytest.raises(PacketError, match="value count 52"):
        decode(bytes(data))
    subject_at = 1 + 4 + len(p.device_id) + 4
    data = bytearray(encode(p))
    data[subject_at] = 0xFF
    with pytest.raises(PacketError, match="UTF-8"):
        decode(bytes(data))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_decode_or_raise_packet_error(data):
    try:
        p = decode(data)
    except PacketError:
        return
    assert p.values.shape == (61,) and np.isfinite(p.values).all()


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 400), st.integers(0, 255)), min_size=1, max_size=6),
       st.integers(0, 300))
def test_mutated_packets_decode_or_raise_packet_error(flips, cut):
    data = bytearray(encode(_packet(1)))
    for at, byte in flips:
        data[at % len(data)] = byte
    try:
        decode(bytes(data[: len(data) - cut % 4]))
    except PacketError:
        pass
