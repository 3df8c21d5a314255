"""Audio files in and out: a pure numpy + stdlib WAV reader and writer, FLAC/OGG via soundfile.

What it offers
--------------
* :func:`read_audio` ``(path, mono=True) -> Audio``: float32 samples at full scale -1..1.
  WAV (RIFF/WAVE) is parsed here: PCM in 8-bit unsigned, 16-, 24- and 32-bit signed
  (also fewer valid bits left-justified in those containers), IEEE float 32 and 64, plain or
  ``WAVE_FORMAT_EXTENSIBLE``, any channel count. Chunks other than ``fmt `` and ``data`` are
  skipped, odd-sized chunks' pad bytes honoured, and the RIFF size field is not trusted (many
  writers get it wrong). Other containers (FLAC, OGG, AIFF, RF64, big-endian RIFX) are read
  through the optional ``soundfile`` package. ``mono=True`` mixes channels to their mean.
* :func:`write_wav` ``(path, samples, rate, sample_format="pcm16") -> Path``: an atomic write of
  ``pcm16``, ``pcm24``, ``pcm32`` or ``float32`` WAV (``WAVE_FORMAT_EXTENSIBLE`` for more than
  two channels or more than 16 bits, as Microsoft recommends).

Conventions
-----------
* Integer PCM maps to float by dividing by ``2 ** (bits - 1)`` (8-bit: ``(v - 128) / 128``)
  and back by multiplying, rounding and clipping to the integer range, so PCM read-write
  round trips are exact. Samples come back as float32, which holds 24 significant bits, so
  32-bit PCM is read to about -144 dBFS. Float files keep values beyond +-1 as they are.
* A ``data`` chunk of zero bytes gives an empty :class:`Audio` (``samples`` of length 0), as
  does writing zero samples: a file can legitimately hold no audio; callers that need audio
  check ``len(audio.samples)``.
* Memory: the file is decoded in blocks into the output array, so peak memory is the float32
  result plus a block.

Raises
------
:class:`~facts.toolkit.errors.FormatError` (one line naming the file) for files that are not
audio, truncated or corrupt WAV (a chunk running past the end of the file, no ``fmt `` or
``data`` chunk, inconsistent sizes, NaN in float data) and codecs other than PCM and float;
:class:`~facts.toolkit.errors.MissingDependencyError` when a non-WAV file needs ``soundfile``
(``pip install 'facts[audio]'``); :class:`FormatError` for paths that are not regular files
(:mod:`facts.toolkit.input_files`); :class:`~facts.toolkit.errors.FactsError` for
:func:`write_wav` inputs that cannot be written.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from .atomic import atomic_file
from .errors import FactsError, FormatError, MissingDependencyError
from .input_files import check_input, open_input

_PCM = 0x0001
_FLOAT = 0x0003
_EXTENSIBLE = 0xFFFE
# The KSDATAFORMAT_SUBTYPE GUIDs end in these 14 bytes; the first two hold the format code.
_GUID_TAIL = bytes.fromhex("000000001000800000aa00389b71")
_CODEC_NAMES = {
    0x0002: "Microsoft ADPCM",
    0x0006: "A-law",
    0x0007: "mu-law",
    0x0011: "IMA ADPCM",
    0x0031: "GSM 6.10",
    0x0050: "MPEG",
    0x0055: "MP3",
    0x0092: "Dolby AC-3",
    0x00FF: "AAC",
}
# Magic numbers (first four bytes) of containers libsndfile reads and this module does not.
_SOUNDFILE_MAGIC = {b"fLaC": "FLAC", b"OggS": "OGG", b"FORM": "AIFF", b"RF64": "RF64", b"RIFX": "RIFX"}
_SOUNDFILE_SUFFIXES = {".flac", ".ogg", ".oga", ".opus", ".aif", ".aiff", ".aifc"}
_BLOCK_BYTES = 1 << 20

# write_wav formats: name -> (format code, bytes per sample)
_WRITE_FORMATS = {"pcm16": (_PCM, 2), "pcm24": (_PCM, 3), "pcm32": (_PCM, 4), "float32": (_FLOAT, 4)}


@dataclass(frozen=True, eq=False)
class Audio:
    """Decoded audio: float32 ``samples`` (``[n]`` when mono, else ``[n, channels]``).

    ``rate`` is samples per second, ``channels`` the source's channel count (also when mixed
    to mono), ``source`` the file read and ``sample_format`` how it was stored (``pcm16``,
    ``pcm24``, ``pcm8``, ``float32``, ``float64``, or soundfile's subtype such as ``vorbis``).
    """

    samples: np.ndarray
    rate: int
    channels: int
    source: Path
    sample_format: str = ""

    @property
    def duration(self) -> float:
        """Length in seconds."""
        return self.samples.shape[0] / self.rate


@dataclass(frozen=True)
class _Fmt:
    code: int  # _PCM or _FLOAT (an EXTENSIBLE header resolved to its sub-format)
    channels: int
    rate: int
    container: int  # bytes per sample

    @property
    def block_align(self) -> int:
        return self.channels * self.container

    @property
    def name(self) -> str:
        return f"{'float' if self.code == _FLOAT else 'pcm'}{8 * self.container}"


def read_audio(path: str | os.PathLike[str], mono: bool = True) -> Audio:
    """Read an audio file to float32 samples in -1..1 (see the module docstring)."""
    path = Path(path)
    f = open_input(path, "audio file")
    with f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(12)
        if head[:4] == b"RIFF" and head[8:12] == b"WAVE":
            return _read_wav(f, path, size, mono)
    if head[:4] in _SOUNDFILE_MAGIC or path.suffix.lower() in _SOUNDFILE_SUFFIXES:
        check_input(path, "audio file")  # soundfile opens it again by name
        return _read_soundfile(path, mono)
    if not head:
        raise FormatError(path, "the file is empty")
    if head[:4] == b"RIFF":
        if len(head) < 12:
            raise FormatError(path, f"the RIFF header is cut short at {len(head)} bytes (truncated file)")
        raise FormatError(path, f"a RIFF file of form {head[8:12]!r}, not WAVE audio")
    raise FormatError(path, f"not a WAV (RIFF/WAVE), FLAC or OGG file (starts with {head[:4]!r})")


def _read_wav(f: BinaryIO, path: Path, size: int, mono: bool) -> Audio:
    fmt: _Fmt | None = None
    data: tuple[int, int] | None = None  # (offset, bytes)
    pos = 12
    while (fmt is None or data is None) and pos + 8 <= size:
        f.seek(pos)
        cid, length = struct.unpack("<4sI", f.read(8))
        body = pos + 8
        if length > size - body:
            name = cid.decode("latin-1")
            raise FormatError(
                path,
                f"chunk {name!r} at byte {pos} declares {length} bytes but only {size - body} follow "
                "(truncated or corrupt file)",
            )
        if cid == b"fmt ":
            fmt = _parse_fmt(path, f.read(length))
        elif cid == b"data":
            data = (body, length)
        pos = body + length + (length & 1)
    if fmt is None:
        raise FormatError(path, "no 'fmt ' chunk: not a valid WAV file")
    if data is None:
        raise FormatError(path, "no 'data' chunk: the WAV file holds no audio (truncated?)")
    offset, length = data
    if length % fmt.block_align:
        raise FormatError(
            path, f"data chunk of {length} bytes is not a whole number of {fmt.block_align}-byte frames"
        )
    frames = length // fmt.block_align
    shape = (frames,) if mono else (frames, fmt.channels)
    out = np.empty(shape, dtype=np.float32)
    per_block = max(1, _BLOCK_BYTES // fmt.block_align)
    f.seek(offset)
    for start in range(0, frames, per_block):
        count = min(per_block, frames - start)
        raw = f.read(count * fmt.block_align)
        if len(raw) != count * fmt.block_align:
            raise FormatError(path, "the file ended inside the data chunk (truncated)", frame=start)
        block = _decode(raw, fmt).reshape(count, fmt.channels)
        if fmt.code == _FLOAT and not np.isfinite(block).all():
            bad = int(np.argwhere(~np.isfinite(block))[0, 0])
            raise FormatError(path, "NaN or infinite sample in float data", frame=start + bad)
        out[start : start + count] = block.mean(axis=1) if mono else block
    return Audio(out, fmt.rate, fmt.channels, path, fmt.name)


def _parse_fmt(path: Path, body: bytes) -> _Fmt:
    if len(body) < 16:
        raise FormatError(path, f"'fmt ' chunk of {len(body)} bytes is too short (needs 16)")
    code, channels, rate, _byte_rate, block_align, bits = struct.unpack("<HHIIHH", body[:16])
    if code == _EXTENSIBLE:
        if len(body) < 40:
            raise FormatError(path, f"WAVE_FORMAT_EXTENSIBLE 'fmt ' chunk of {len(body)} bytes is too short (needs 40)")
        guid = body[24:40]
        if guid[2:] != _GUID_TAIL:
            raise FormatError(path, f"unsupported WAVE_FORMAT_EXTENSIBLE sub-format {guid.hex()}")
        code = struct.unpack("<H", guid[:2])[0]
    if code not in (_PCM, _FLOAT):
        name = _CODEC_NAMES.get(code, "unknown codec")
        raise FormatError(
            path, f"unsupported WAV codec 0x{code:04X} ({name}): only PCM and IEEE float are read; convert to PCM WAV"
        )
    if channels < 1:
        raise FormatError(path, "'fmt ' chunk declares 0 channels")
    if rate < 1:
        raise FormatError(path, "'fmt ' chunk declares a sample rate of 0")
    if block_align % channels:
        raise FormatError(path, f"block align {block_align} is not a multiple of the {channels} channels")
    container = block_align // channels
    ok = container in (1, 2, 3, 4) if code == _PCM else container in (4, 8)
    if not ok or not 0 < bits <= 8 * container:
        kind = "PCM" if code == _PCM else "float"
        raise FormatError(path, f"unsupported {kind} sample layout: {bits} bits in {container}-byte containers")
    return _Fmt(code, channels, rate, container)


def _decode(raw: bytes, fmt: _Fmt) -> np.ndarray:
    """Bytes of whole frames to float32 full scale (interleaved, flat)."""
    if fmt.code == _FLOAT:
        return np.frombuffer(raw, dtype="<f4" if fmt.container == 4 else "<f8").astype(np.float32)
    if fmt.container == 1:
        return (np.frombuffer(raw, dtype=np.uint8).astype(np.float32) - 128) * np.float32(1 / 128)
    if fmt.container == 3:
        # Place each 3-byte sample in the top of a 4-byte word: a signed 32-bit value.
        wide = np.zeros((len(raw) // 3, 4), dtype=np.uint8)
        wide[:, 1:] = np.frombuffer(raw, dtype=np.uint8).reshape(-1, 3)
        values = wide.view("<i4").ravel()
        return values.astype(np.float32) * np.float32(2.0**-31)
    dtype = "<i2" if fmt.container == 2 else "<i4"
    return np.frombuffer(raw, dtype=dtype).astype(np.float32) * np.float32(2.0 ** (1 - 8 * fmt.container))


def _read_soundfile(path: Path, mono: bool) -> Audio:
    try:
        import soundfile
    except ImportError:
        raise MissingDependencyError("soundfile", f"reading {path}", extra="audio") from None
    try:
        info = soundfile.info(str(path))
        samples, rate = soundfile.read(str(path), dtype="float32", always_2d=True)
    except (RuntimeError, OSError, ValueError) as e:
        message = " ".join(str(e).split())
        raise FormatError(path, f"cannot decode audio: {message}") from None
    channels = int(samples.shape[1])
    subtype = info.subtype.lower().replace("_", "")
    subtype = {"float": "float32", "double": "float64", "pcms8": "pcm8", "pcmu8": "pcm8"}.get(subtype, subtype)
    out = samples.mean(axis=1, dtype=np.float32) if mono else np.ascontiguousarray(samples)
    return Audio(out, int(rate), channels, path, subtype)


def write_wav(
    path: str | os.PathLike[str], samples: np.ndarray, rate: int, sample_format: str = "pcm16"
) -> Path:
    """Write float ``samples`` (``[n]`` or ``[n, channels]``, full scale -1..1) as a WAV file.

    ``sample_format`` is ``pcm16``, ``pcm24``, ``pcm32`` or ``float32``. PCM values outside
    -1..1 are clipped. The file appears atomically; returns its path.
    """
    path = Path(path)
    if sample_format not in _WRITE_FORMATS:
        raise FactsError(f"{path}: unknown sample format {sample_format!r} (choose {', '.join(_WRITE_FORMATS)})")
    x = np.asarray(samples)
    if not np.issubdtype(x.dtype, np.floating):
        raise FactsError(f"{path}: write_wav takes float samples in -1..1, got {x.dtype} (scale integers first)")
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or not 1 <= x.shape[1] <= 0xFFFF:
        raise FactsError(f"{path}: samples must be [n] or [n, channels], got shape {np.shape(samples)}")
    if isinstance(rate, bool) or not isinstance(rate, (int, np.integer)) or not 1 <= rate <= 0xFFFFFFFF:
        raise FactsError(f"{path}: sample rate must be a positive whole number, got {rate!r}")
    code, width = _WRITE_FORMATS[sample_format]
    frames, channels = x.shape
    block_align = channels * width
    data_bytes = frames * block_align
    header = _header(code, channels, int(rate), width, frames)
    if len(header) + data_bytes + (data_bytes & 1) - 8 > 0xFFFFFFFF:
        raise FactsError(f"{path}: {frames} frames of {block_align} bytes exceed the 4 GiB WAV limit")
    per_block = max(1, _BLOCK_BYTES // block_align)
    with atomic_file(path) as tmp, open(tmp, "wb") as f:
        f.write(header)
        for start in range(0, frames, per_block):
            block = x[start : start + per_block]
            finite = np.isfinite(block)
            if not finite.all():
                bad = start + int(np.argwhere(~finite)[0, 0])
                raise FactsError(f"{path}: sample at frame {bad} is NaN or infinite; nothing was written")
            f.write(_encode(block, code, width))
        if data_bytes & 1:
            f.write(b"\x00")
    return path


def _header(code: int, channels: int, rate: int, width: int, frames: int) -> bytes:
    """RIFF header, ``fmt `` (and for float ``fact``) chunk and the ``data`` chunk header."""
    bits = 8 * width
    block_align = channels * width
    common = struct.pack("<HIIHH", channels, rate, rate * block_align, block_align, bits)
    if channels > 2 or bits > 16:
        mask = {1: 0x4, 2: 0x3}.get(channels, 0)
        guid = struct.pack("<H", code) + _GUID_TAIL
        fmt = struct.pack("<H", _EXTENSIBLE) + common + struct.pack("<HHI", 22, bits, mask) + guid
    elif code == _FLOAT:
        fmt = struct.pack("<H", code) + common + struct.pack("<H", 0)
    else:
        fmt = struct.pack("<H", code) + common
    chunks = struct.pack("<4sI", b"fmt ", len(fmt)) + fmt
    if code == _FLOAT:  # non-PCM data carries a 'fact' chunk with the frame count
        chunks += struct.pack("<4sII", b"fact", 4, frames)
    data_bytes = frames * block_align
    riff_size = 4 + len(chunks) + 8 + data_bytes + (data_bytes & 1)
    return struct.pack("<4sI4s", b"RIFF", riff_size & 0xFFFFFFFF, b"WAVE") + chunks + struct.pack(
        "<4sI", b"data", data_bytes
    )


def _encode(block: np.ndarray, code: int, width: int) -> bytes:
    """Float frames ``[n, channels]`` to interleaved little-endian sample bytes."""
    if code == _FLOAT:
        return block.astype("<f4").tobytes()
    scale = float(2 ** (8 * width - 1))
    values = np.clip(np.rint(block.astype(np.float64) * scale), -scale, scale - 1)
    if width == 2:
        return values.astype("<i2").tobytes()
    words = values.astype("<i4")
    if width == 4:
        return words.tobytes()
    return words.reshape(-1, 1).view(np.uint8)[:, :3].tobytes()
