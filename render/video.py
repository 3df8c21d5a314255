"""Video files with sound: RGB frames and mono audio encoded with PyAV (the ``video`` extra).

- :func:`write_video` encodes frames at a frame rate, with optional audio, into the container
  the file name asks for (:data:`CONTAINERS`): ``.mp4`` as H.264 (yuv420p) + AAC, for
  players and editors, or ``.webm`` as VP9 + Opus, which every open browser build plays.
  Frame ``i`` is shown at ``i / fps`` and audio sample ``k`` at ``k / rate``, both from zero,
  so what starts together in the inputs starts together on screen; the audio is cut or
  padded with silence to the video's length and resampled to :data:`AUDIO_RATE`.
- :func:`audio_span` cuts a take's audio to a span of the animation's clock.
- :func:`require_av` imports PyAV or says which extra to install.

PyAV's wheels ship their own FFmpeg (with libx264, libvpx and libopus), so nothing else needs
installing. Files are written atomically and carry ``facts facts.video 1`` in their
``comment`` tag. Raises :class:`~facts.toolkit.errors.MissingDependencyError` without PyAV,
:class:`~facts.toolkit.errors.FactsError` for a file name of no known container, a frame
rate out of range or frames of changing size, and :class:`ValueError` for malformed arrays.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from fractions import Fraction
from os import PathLike
from pathlib import Path
from types import ModuleType

import numpy as np

from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FactsError, MissingDependencyError

SCHEMA = "facts.video"
SCHEMA_VERSION = 1
_TAG = f"facts {SCHEMA} {SCHEMA_VERSION}"
#: Sample rate of the encoded audio (Opus codes 48 kHz only; AAC is given the same).
AUDIO_RATE = 48000
#: Highest frame rate written (the rig's capture rates are 60 Hz and below; 240 leaves room).
MAX_VIDEO_FPS = 240.0
#: Suffix -> (FFmpeg container format, video encoder, audio encoder, encoder options).
CONTAINERS: dict[str, tuple[str, str, str, dict[str, str]]] = {
    ".mp4": ("mp4", "libx264", "aac", {"preset": "veryfast", "crf": "20"}),
    ".webm": ("webm", "libvpx-vp9", "libopus", {"deadline": "realtime", "cpu-used": "8", "crf": "32", "b": "0"}),
}
_MUXER_OPTIONS = {".mp4": {"movflags": "+faststart"}, ".webm": {}}


def require_av() -> ModuleType:
    """The ``av`` module (PyAV); :class:`MissingDependencyError` naming the ``video`` extra without it."""
    try:
        import av
    except ImportError:
        raise MissingDependencyError("av", "writing MP4 or WebM video", "video") from None
    return av


def container_of(path: str | PathLike[str]) -> str:
    """The suffix of ``path`` if it names a video container we write, else a :class:`FactsError`."""
    suffix = Path(path).suffix.lower()
    if suffix not in CONTAINERS:
        raise FactsError(f"{path}: a video must be named {' or '.join(CONTAINERS)} (H.264+AAC or VP9+Opus)")
    return suffix


def audio_span(samples: np.ndarray, rate: int, start: float, seconds: float, offset: float = 0.0) -> np.ndarray:
    """The audio heard from ``start`` for ``seconds`` on the animation's clock: float32 ``[round(seconds * rate)]``.

    ``offset`` is when the audio starts on that clock (positive: it starts late), as in a
    manifest's ``offset`` column. Where the audio does not reach, silence.
    """
    x = np.asarray(samples, np.float32)
    if x.ndim != 1:
        raise ValueError(f"audio must be mono [samples], got shape {x.shape}")
    need = max(0, round(seconds * rate))
    first = round((start - offset) * rate)
    out = np.zeros(need, np.float32)
    lo, hi = max(first, 0), min(first + need, x.shape[0])
    if hi > lo:
        out[lo - first : hi - first] = x[lo:hi]
    return out


def _rgb(frame: np.ndarray) -> np.ndarray:
    a = np.asarray(frame)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3 or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"frames must be uint8 [height, width, 3], got {a.dtype} {a.shape}")
    h, w = a.shape[0] + a.shape[0] % 2, a.shape[1] + a.shape[1] % 2
    if (h, w) != a.shape[:2]:  # yuv420p halves the chroma planes: pad odd sides with black
        padded = np.zeros((h, w, 3), np.uint8)
        padded[: a.shape[0], : a.shape[1]] = a
        a = padded
    return np.ascontiguousarray(a)


def _frame_rate(fps: float) -> Fraction:
    if not (math.isfinite(fps) and 0 < fps <= MAX_VIDEO_FPS):
        raise FactsError(f"a video's frame rate must be in (0, {MAX_VIDEO_FPS:g}] fps, got {fps:g}")
    # 29.97 and friends are 30000/1001; whole rates stay whole.
    return Fraction(fps).limit_denominator(1001)


def _audio_frame(av: ModuleType, samples: np.ndarray, pts: int):
    """Mono float samples as a packed-float frame; PyAV converts and re-blocks it for the encoder."""
    frame = av.AudioFrame.from_ndarray(np.ascontiguousarray(samples, np.float32)[None], format="flt", layout="mono")
    frame.sample_rate = AUDIO_RATE
    frame.pts = pts
    frame.time_base = Fraction(1, AUDIO_RATE)
    return frame


def write_video(
    path: str | PathLike[str],
    frames: Iterable[np.ndarray],
    fps: float,
    audio: np.ndarray | None = None,
    audio_rate: int | None = None,
) -> tuple[Path, int]:
    """Encode ``frames`` (uint8 [H, W, 3] each, one size) at ``fps`` with mono ``audio`` at ``audio_rate``.

    The container follows ``path``'s suffix (:data:`CONTAINERS`). ``frames`` may be any
    iterable, so long takes stream through without being held in memory. The audio is
    resampled to :data:`AUDIO_RATE` and cut or padded to the video's length. Returns
    ``(path, frames written)``; writes atomically.
    """
    from facts.toolkit.resample import resample_audio

    suffix = container_of(path)
    av = require_av()
    rate = _frame_rate(fps)
    fmt, vcodec, acodec, options = CONTAINERS[suffix]
    sound = None
    if audio is not None:
        if audio_rate is None or audio_rate <= 0:
            raise ValueError("audio needs its sample rate")
        sound = resample_audio(np.asarray(audio, np.float32), int(audio_rate), AUDIO_RATE)
        if sound.ndim != 1:
            raise ValueError(f"audio must be mono [samples], got shape {sound.shape}")
    n = 0
    with atomic_file(path) as tmp:
        with av.open(str(tmp), "w", format=fmt, options=_MUXER_OPTIONS[suffix]) as container:
            container.metadata["comment"] = _TAG
            stream = container.add_stream(vcodec, rate=rate, options=options)
            stream.pix_fmt = "yuv420p"
            voice = container.add_stream(acodec, rate=AUDIO_RATE, layout="mono") if sound is not None else None
            shape = None
            for frame in frames:
                rgb = _rgb(frame)
                if shape is None:
                    shape = rgb.shape
                    stream.width, stream.height = shape[1], shape[0]
                elif rgb.shape != shape:
                    raise FactsError(f"{path}: frame {n} is {rgb.shape[1]}x{rgb.shape[0]}, "
                                     f"the first {shape[1]}x{shape[0]}")
                picture = av.VideoFrame.from_ndarray(rgb, format="rgb24")
                picture.pts = n
                picture.time_base = 1 / rate
                container.mux(stream.encode(picture))
                if voice is not None:
                    # the sound of this frame's span (silence past the audio's end), sent with the
                    # picture so the muxer interleaves the two as it goes
                    lo, hi = round(n / rate * AUDIO_RATE), round((n + 1) / rate * AUDIO_RATE)
                    block = np.zeros(hi - lo, np.float32)
                    piece = sound[lo:hi]
                    block[: len(piece)] = piece
                    container.mux(voice.encode(_audio_frame(av, block, lo)))
                n += 1
            if n == 0:
                raise FactsError(f"{path}: no frames to write")
            container.mux(stream.encode(None))
            if voice is not None:
                container.mux(voice.encode(None))
    return Path(path), n
