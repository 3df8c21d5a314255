"""The WAV reader/writer: the bundled sample, round trips, hand-built headers and bad files."""

from __future__ import annotations

import struct
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facts.toolkit.errors import FactsError, FormatError, MissingDependencyError
from facts.toolkit.wav import Audio, read_audio, write_wav

GUID_TAIL = bytes.fromhex("000000001000800000aa00389b71")
FORMATS = ["pcm16", "pcm24", "pcm32", "float32"]


def chunk(cid: bytes, body: bytes) -> bytes:
    """One RIFF chunk with its pad byte when the body is odd-sized."""
    return struct.pack("<4sI", cid, len(body)) + body + (b"\x00" if len(body) % 2 else b"")


def riff(*chunks: bytes) -> bytes:
    body = b"WAVE" + b"".join(chunks)
    return struct.pack("<4sI", b"RIFF", len(body)) + body


def fmt_body(code: int, channels: int, rate: int, width: int, bits: int | None = None) -> bytes:
    bits = 8 * width if bits is None else bits
    return struct.pack("<HHIIHH", code, channels, rate, rate * channels * width, channels * width, bits)


def extensible_body(sub: int, channels: int, rate: int, width: int, valid: int) -> bytes:
    return (fmt_body(0xFFFE, channels, rate, width) + struct.pack("<HHI", 22, valid, 0) + struct.pack("<H", sub)
            + GUID_TAIL)


def put(tmp_path: Path, data: bytes, name: str = "x.wav") -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


def test_bundled_facegood_sample(samples: Path) -> None:
    path = samples / "facegood" / "1114_2_01.wav"
    audio = read_audio(path)
    assert (audio.rate, audio.channels, audio.sample_format) == (16000, 1, "pcm16")
    assert audio.samples.dtype == np.float32 and audio.samples.ndim == 1
    assert audio.samples.shape[0] == 1757712
    assert audio.duration == pytest.approx(109.857, abs=1e-3)
    # Independent decoding: this file is a canonical 44-byte header then int16 samples.
    raw = np.frombuffer(path.read_bytes()[44:], dtype="<i2")
    np.testing.assert_array_equal(audio.samples, raw.astype(np.float32) / 32768)
    assert audio.samples.std() > 0.01  # real speech, not silence
    two_d = read_audio(path, mono=False)
    assert two_d.samples.shape == (1757712, 1)


def grid(rng: np.random.Generator, fmt: str, frames: int, channels: int) -> np.ndarray:
    """Random samples that the format represents exactly."""
    if fmt == "float32":
        return rng.uniform(-1.5, 1.5, (frames, channels)).astype(np.float32)
    bits = {"pcm16": 16, "pcm24": 24, "pcm32": 32}[fmt]
    lo, hi = -(2 ** (bits - 1)), 2 ** (bits - 1)
    return (rng.integers(lo, hi, (frames, channels)) / 2.0 ** (bits - 1)).astype(np.float32)


@settings(max_examples=40, deadline=None)
@given(
    fmt=st.sampled_from(FORMATS),
    frames=st.integers(0, 300),
    channels=st.integers(1, 8),
    rate=st.sampled_from([8000, 16000, 22050, 44100, 48000, 96000, 7]),
    seed=st.integers(0, 2**32 - 1),
)
def test_round_trip_every_format(tmp_path_factory, fmt, frames, channels, rate, seed) -> None:
    x = grid(np.random.default_rng(seed), fmt, frames, channels)
    path = write_wav(tmp_path_factory.mktemp("rt") / "a.wav", x, rate, fmt)
    audio = read_audio(path, mono=False)
    assert (audio.rate, audio.channels, audio.sample_format) == (rate, channels, fmt)
    assert audio.samples.dtype == np.float32 and audio.samples.shape == (frames, channels)
    # float32 keeps 24 significant bits, so 32-bit PCM comes back to within one 2**-31 step.
    atol = 2.0**-31 if fmt == "pcm32" else 0.0
    np.testing.assert_allclose(audio.samples, x, rtol=0, atol=atol)
    mono = read_audio(path)
    assert mono.samples.shape == (frames,)
    np.testing.assert_allclose(mono.samples, x.mean(axis=1), rtol=0, atol=1e-6)


def test_written_files_decode_like_libsndfile(tmp_path: Path) -> None:
    soundfile = pytest.importorskip("soundfile")
    rng = np.random.default_rng(3)
    for fmt in FORMATS:
        for channels in (1, 2, 5):
            x = grid(rng, fmt, 257, channels)
            path = write_wav(tmp_path / f"{fmt}-{channels}.wav", x, 44100, fmt)
            theirs, rate = soundfile.read(str(path), dtype="float32", always_2d=True)
            assert rate == 44100
            np.testing.assert_array_equal(read_audio(path, mono=False).samples, theirs)


def test_1d_input_and_clipping(tmp_path: Path) -> None:
    path = write_wav(tmp_path / "c.wav", np.array([0.0, 1.0, -1.0, 1.5, -2.0, 0.5]), 16000)
    got = read_audio(path).samples
    np.testing.assert_array_equal(got, np.array([0, 32767, -32768, 32767, -32768, 16384]) / 32768)
    assert path.read_bytes()[:4] == b"RIFF"
    assert [p.name for p in tmp_path.iterdir()] == ["c.wav"]  # no temporary left behind


@settings(max_examples=20, deadline=None)
@given(frames=st.integers(1, 200), channels=st.integers(1, 6), seed=st.integers(0, 2**32 - 1))
def test_hand_built_8bit_unsigned(tmp_path_factory, frames, channels, seed) -> None:
    raw = np.random.default_rng(seed).integers(0, 256, frames * channels).astype(np.uint8)
    data = riff(chunk(b"fmt ", fmt_body(1, channels, 11025, 1)), chunk(b"data", raw.tobytes()))
    audio = read_audio(put(tmp_path_factory.mktemp("u8"), data), mono=False)
    expected = (raw.astype(np.float32) - 128) / 128
    np.testing.assert_array_equal(audio.samples, expected.reshape(frames, channels))
    assert (audio.rate, audio.sample_format) == (11025, "pcm8")


@settings(max_examples=20, deadline=None)
@given(frames=st.integers(1, 200), channels=st.integers(1, 6), seed=st.integers(0, 2**32 - 1))
def test_hand_built_float64(tmp_path_factory, frames, channels, seed) -> None:
    values = np.random.default_rng(seed).uniform(-1, 1, (frames, channels))
    data = riff(chunk(b"fmt ", fmt_body(3, channels, 48000, 8) + b"\x00\x00"),
                chunk(b"fact", struct.pack("<I", frames)),
                chunk(b"data", values.astype("<f8").tobytes()))
    audio = read_audio(put(tmp_path_factory.mktemp("f64"), data), mono=False)
    np.testing.assert_array_equal(audio.samples, values.astype(np.float32))
    assert audio.sample_format == "float64"


def test_hand_built_extensible_24_in_32_with_odd_chunks(tmp_path: Path) -> None:
    # 24 valid bits left-justified in 32-bit containers, 3 channels, and chunk clutter: an
    # odd-sized unknown chunk (with its pad byte) before fmt, a LIST chunk, data before nothing.
    values = np.array([[0, 1, -1], [2**23 - 1, -(2**23), 12345]], dtype=np.int64)
    words = (values << 8).astype("<i4")
    data = riff(
        chunk(b"junk", b"abc"),
        chunk(b"fmt ", extensible_body(1, 3, 32000, 4, 24)),
        chunk(b"LIST", b"INFOISFT\x05\x00\x00\x00facts\x00"),
        chunk(b"data", words.tobytes()),
    )
    audio = read_audio(put(tmp_path, data), mono=False)
    np.testing.assert_array_equal(audio.samples, values / 2.0**23)
    assert (audio.rate, audio.channels) == (32000, 3)


def test_hand_built_extensible_float_data_before_fmt(tmp_path: Path) -> None:
    values = np.array([[0.25, -0.5], [1.25, 0.0], [-0.125, 0.75]], dtype="<f4")
    data = riff(chunk(b"data", values.tobytes()), chunk(b"fmt ", extensible_body(3, 2, 8000, 4, 32)))
    audio = read_audio(put(tmp_path, data))
    np.testing.assert_array_equal(audio.samples, values.mean(axis=1))


def test_packed_24_bit_odd_length_data(tmp_path: Path) -> None:
    # Three frames of mono 24-bit: a 9-byte data chunk, padded, followed by another chunk.
    values = np.array([-(2**23), 2**23 - 1, 77])
    packed = b"".join(int(v).to_bytes(3, "little", signed=True) for v in values)
    data = riff(chunk(b"fmt ", fmt_body(1, 1, 16000, 3)), chunk(b"data", packed), chunk(b"cue ", b"\x00" * 4))
    np.testing.assert_array_equal(read_audio(put(tmp_path, data)).samples, values / 2.0**23)


def test_zero_length_data_is_empty_audio(tmp_path: Path) -> None:
    data = riff(chunk(b"fmt ", fmt_body(1, 2, 16000, 2)), chunk(b"data", b""))
    audio = read_audio(put(tmp_path, data), mono=False)
    assert isinstance(audio, Audio) and audio.samples.shape == (0, 2) and audio.duration == 0
    assert read_audio(put(tmp_path, data)).samples.shape == (0,)
    written = write_wav(tmp_path / "empty.wav", np.zeros((0, 3), np.float32), 8000)
    assert read_audio(written, mono=False).samples.shape == (0, 3)


def bad(path: Path, *fragments: str) -> None:
    with pytest.raises(FormatError) as err:
        read_audio(path)
    message = str(err.value)
    assert "\n" not in message and str(path) in message
    for fragment in fragments:
        assert fragment in message


PCM16 = chunk(b"fmt ", fmt_body(1, 1, 16000, 2))


def test_truncated_data_chunk(tmp_path: Path) -> None:
    whole = riff(PCM16, chunk(b"data", b"\x01\x00" * 100))
    bad(put(tmp_path, whole[:-51]), "'data'", "truncated")


def test_truncated_header(tmp_path: Path) -> None:
    bad(put(tmp_path, riff(PCM16)[:30]), "'fmt '", "truncated")
    bad(put(tmp_path, b"RIFF\x04\x00"), "truncated")


def test_no_fmt_chunk(tmp_path: Path) -> None:
    bad(put(tmp_path, riff(chunk(b"data", b"\x00" * 8))), "no 'fmt '")


def test_no_data_chunk(tmp_path: Path) -> None:
    bad(put(tmp_path, riff(PCM16, chunk(b"LIST", b"abcd"))), "no 'data'")


def test_not_riff(tmp_path: Path) -> None:
    bad(put(tmp_path, b"hello, this is text\n"), "not a WAV")
    bad(put(tmp_path, b""), "empty")
    bad(put(tmp_path, struct.pack("<4sI4s", b"RIFF", 4, b"AVI ")), "not WAVE")


@pytest.mark.parametrize("code, name", [(2, "Microsoft ADPCM"), (7, "mu-law"), (0x55, "MP3"), (0x1234, "unknown")])
def test_unsupported_codec(tmp_path: Path, code: int, name: str) -> None:
    data = riff(chunk(b"fmt ", fmt_body(code, 1, 8000, 1, bits=4)), chunk(b"data", b"\x00" * 8))
    bad(put(tmp_path, data), f"0x{code:04X}", name)


def test_unsupported_extensible_guid(tmp_path: Path) -> None:
    body = fmt_body(0xFFFE, 1, 8000, 2) + struct.pack("<HHI", 22, 16, 4) + b"\x01\x00" + b"\x11" * 14
    bad(put(tmp_path, riff(chunk(b"fmt ", body), chunk(b"data", b"\x00" * 4))), "sub-format")


def test_inconsistent_layouts(tmp_path: Path) -> None:
    bad(put(tmp_path, riff(PCM16, chunk(b"data", b"\x00" * 5))), "whole number of 2-byte frames")
    bad(put(tmp_path, riff(chunk(b"fmt ", b"\x01\x00" * 4), chunk(b"data", b""))), "too short")
    bad(put(tmp_path, riff(chunk(b"fmt ", fmt_body(1, 0, 8000, 2)), chunk(b"data", b""))), "0 channels")
    bad(put(tmp_path, riff(chunk(b"fmt ", fmt_body(1, 1, 8000, 5)), chunk(b"data", b""))), "unsupported PCM")
    bad(put(tmp_path, riff(chunk(b"fmt ", fmt_body(3, 1, 8000, 2)), chunk(b"data", b""))), "unsupported float")
    bad(put(tmp_path, riff(chunk(b"fmt ", fmt_body(1, 1, 8000, 2, bits=17)), chunk(b"data", b""))), "17 bits")


def test_nan_in_float_data(tmp_path: Path) -> None:
    values = np.array([0.0, 0.5, np.nan, 0.1], dtype="<f4")
    data = riff(chunk(b"fmt ", fmt_body(3, 1, 8000, 4) + b"\x00\x00"), chunk(b"data", values.tobytes()))
    bad(put(tmp_path, data), "frame 2", "NaN")


def test_missing_file_is_a_facts_error(tmp_path: Path) -> None:
    with pytest.raises(FactsError, match="absent.wav: no such audio file"):
        read_audio(tmp_path / "absent.wav")


def test_flac_through_soundfile(tmp_path: Path) -> None:
    soundfile = pytest.importorskip("soundfile")
    x = grid(np.random.default_rng(5), "pcm16", 500, 2)
    path = tmp_path / "a.flac"
    soundfile.write(str(path), x, 22050, subtype="PCM_16")
    audio = read_audio(path, mono=False)
    np.testing.assert_array_equal(audio.samples, x)
    assert (audio.rate, audio.channels, audio.sample_format) == (22050, 2, "pcm16")
    np.testing.assert_allclose(read_audio(path).samples, x.mean(axis=1), atol=1e-7)
    bad(put(tmp_path, b"fLaC" + b"\x00" * 40, "broken.flac"), "cannot decode")


def test_flac_without_soundfile_says_what_to_install(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "soundfile", None)  # import soundfile now raises ImportError
    path = put(tmp_path, b"fLaC" + b"\x00" * 40, "a.flac")
    with pytest.raises(MissingDependencyError) as err:
        read_audio(path)
    assert "pip install 'facts[audio]'" in str(err.value) and str(path) in str(err.value)


def test_write_errors(tmp_path: Path) -> None:
    target = tmp_path / "w.wav"
    with pytest.raises(FactsError, match="frame 1"):
        write_wav(target, np.array([0.0, np.inf, 0.0]), 16000)
    with pytest.raises(FactsError, match="unknown sample format"):
        write_wav(target, np.zeros(3), 16000, "pcm12")
    with pytest.raises(FactsError, match="float samples"):
        write_wav(target, np.zeros(3, dtype=np.int16), 16000)
    with pytest.raises(FactsError, match="sample rate"):
        write_wav(target, np.zeros(3), 0)
    with pytest.raises(FactsError, match="shape"):
        write_wav(target, np.zeros((2, 2, 2)), 16000)
    assert list(tmp_path.iterdir()) == []
