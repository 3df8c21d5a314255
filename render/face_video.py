"""Face videos: takes rendered side by side with captions, a time code and the current viseme, with sound.

- :func:`compose` lays out one video frame: each panel under its caption (a style label,
  say), and under the faces a bar with the time code (``HH:MM:SS:FF`` at the video's rate and
  the frame number) and the viseme being spoken.
- :func:`face_frames` renders the takes with :func:`facts.render.takes.render_takes` in
  chunks of bounded memory and yields the composed frames, so a long take never sits in
  memory whole.
- :func:`write_face_video` puts the two together with the take's audio into an MP4 or WebM
  file (:func:`facts.render.video.write_video`).

:data:`VISEME_WORDS` says each viseme in letters the caption font draws (its Polly names
differ only by case: ``S`` and ``s``, ``T`` and ``t``, ``E`` and ``e``). Raises what
:func:`render_takes` and :func:`write_video` raise.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache
from os import PathLike
from pathlib import Path

import numpy as np

from facts.phonemes.visemes import VISEMES
from facts.toolkit.clip import Clip

from .blendshape_mesh import BlendshapeMesh
from .image_io import label

#: Each viseme as the sounds it covers (Polly en-GB's table), in the caption font's letters.
VISEME_WORDS: dict[str, str] = {
    "sil": "SILENCE", "p": "P B M", "t": "T D N L", "S": "SH CH J", "T": "TH", "f": "F V", "k": "K G NG H",
    "i": "EE I Y", "r": "R", "s": "S Z", "u": "OO W", "@": "SCHWA", "a": "AH AI OW", "e": "AY", "E": "EH ER UH",
    "O": "AW OY O",
}
_INK = (235, 235, 235)
_BAR = (0, 0, 0)
_VISEME_PREFIX = "VISEME "
#: Pixels between panels.
GAP = 4
#: Rendered pixels held at once (frames x panels x size x size x 3 bytes), about 96 MB.
_CHUNK_BYTES = 96 << 20


@dataclass(frozen=True)
class VisemeTrack:
    """The viseme spoken at each frame of a take (indices into ``VISEMES``) and that take's frame rate."""

    ids: np.ndarray
    fps: float

    def at(self, seconds: float) -> str:
        """The viseme at ``seconds`` (the nearest frame; ``sil`` outside the track)."""
        i = int(round(seconds * self.fps))
        return VISEMES[int(self.ids[i])] if 0 <= i < len(self.ids) else "sil"


def time_code(frame: int, fps: float) -> str:
    """``HH:MM:SS:FF`` of ``frame`` at ``fps`` (FF counts the frames since the second began)."""
    seconds = int(frame / fps + 1e-9)
    ff = frame - math.ceil(seconds * fps - 1e-9)
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h:02d}:{m:02d}:{s:02d}:{ff:02d}"


def _scale(size: int) -> int:
    return max(1, size // 160)


@lru_cache(maxsize=512)
def _text_box(text: str, scale: int) -> tuple[int, int]:
    """(width, height) of the ink :func:`label` puts down for ``text`` from (0, 0), measured, so any font fits."""
    canvas = np.zeros((32 * scale, 16 * scale * max(1, len(text)) + 8, 3), np.uint8)
    ink = label(canvas, text, (0, 0), (255, 255, 255), scale).max(-1) > 0
    rows, cols = np.flatnonzero(ink.any(1)), np.flatnonzero(ink.any(0))
    return (int(cols[-1]) + 1 if cols.size else 0, int(rows[-1]) + 1 if rows.size else 0)


def bar_height(size: int, lines: int = 1) -> int:
    """Pixel height of a caption bar of ``lines`` lines over (or under) panels ``size`` pixels wide."""
    line = _text_box("MgjyHQ|", _scale(size))[1]
    return lines * (line + 3) + 3


def _bar(width: int, size: int, lines: int = 1) -> np.ndarray:
    return np.full((bar_height(size, lines), width, 3), _BAR, np.uint8)


def _fit(text: str, width: int, scale: int) -> str:
    """``text`` cut to what fits in ``width`` pixels with a 3-pixel margin each side."""
    while len(text) > 1 and _text_box(text, scale)[0] > width - 6:
        text = text[:-1]
    return text


@lru_cache(maxsize=64)
def _head(caption: str, size: int) -> np.ndarray:
    """The caption bar over a panel (the same on every frame of a video, so drawn once)."""
    scale = _scale(size)
    return label(_bar(size, size), _fit(caption, size, scale), (3, 3), _INK, scale)


@lru_cache(maxsize=64)
def _one_line(template: str, width: int, scale: int) -> bool:
    """Whether a clock shaped like ``template`` and the widest viseme fit side by side in ``width``."""
    widest_digit = max("0123456789", key=lambda d: _text_box(d, scale)[0])
    clock = re.sub(r"[0-9]", widest_digit, template)
    longest = max(_text_box(_VISEME_PREFIX + w, scale)[0] for w in VISEME_WORDS.values())
    return _text_box(clock, scale)[0] + 12 * scale + longest + 6 <= width


def compose(panels: np.ndarray, captions: Sequence[str], clock: str, viseme: str | None) -> np.ndarray:
    """One frame: ``panels`` [P, S, S, 3] side by side under their captions, ``clock`` and ``viseme`` below.

    Panels are :data:`GAP` pixels apart. The viseme goes beside the clock when the longest of
    :data:`VISEME_WORDS` fits there with a clock of that many digits, else on a second line,
    so every frame of a video has the same size.
    """
    n, size = panels.shape[0], panels.shape[1]
    scale = _scale(size)
    width = n * size + (n - 1) * GAP
    one_line = viseme is None or _one_line(re.sub(r"[0-9]", "0", clock), width, scale)
    foot = label(_bar(width, size, 1 if one_line else 2), _fit(clock, width, scale), (3, 3), _INK, scale)
    if viseme is not None:
        text = _fit(_VISEME_PREFIX + VISEME_WORDS.get(viseme, viseme), width, scale)
        at = (width - 3 - _text_box(text, scale)[0], 3) if one_line else (3, bar_height(size))
        foot = label(foot, text, at, _INK, scale)
    top = bar_height(size)
    out = np.zeros((top + size + foot.shape[0], width, 3), np.uint8)
    for k, (panel, caption) in enumerate(zip(panels, captions)):
        x = k * (size + GAP)
        out[:top, x : x + size] = _head(caption, size)
        out[top : top + size, x : x + size] = panel
    out[top + size :] = foot
    return out


def face_frames(
    mesh: BlendshapeMesh,
    clips: Sequence[Clip],
    captions: Sequence[str],
    *,
    fps: float,
    first: int,
    count: int,
    size: int = 256,
    smooth: bool = True,
    visemes: VisemeTrack | None = None,
) -> Iterator[np.ndarray]:
    """Composed frames ``first .. first + count - 1`` (at ``fps``) of ``clips``, rendered chunk by chunk."""
    from .takes import render_takes

    chunk = max(1, _CHUNK_BYTES // (len(clips) * size * size * 3))
    digits = len(str(first + count - 1))  # zero-padded: a clock of one shape keeps the layout still
    done = 0
    while done < count:
        n = min(chunk, count - done)
        # start and length as whole frames: render_takes rounds them back to exactly these
        panels = render_takes(mesh, clips, captions, fps=fps, start=(first + done) / fps, seconds=n / fps,
                              size=size, smooth=smooth, captions=False)
        for i, frame in enumerate(panels):
            k = first + done + i
            clock = f"{time_code(k, fps)}  F {k:0{digits}d}"
            yield compose(frame, captions, clock, visemes.at(k / fps) if visemes else None)
        if len(panels) < n:  # the shortest clip ended
            return
        done += n


def write_face_video(
    path: str | PathLike[str],
    mesh: BlendshapeMesh,
    clips: Sequence[Clip],
    captions: Sequence[str],
    *,
    fps: float,
    start: float = 0.0,
    seconds: float | None = None,
    size: int = 256,
    smooth: bool = True,
    audio: tuple[np.ndarray, int, float] | None = None,
    visemes: VisemeTrack | None = None,
) -> tuple[Path, int]:
    """Render ``clips`` as a video at ``fps`` from ``start`` for ``seconds`` (None: to the end of the shortest).

    ``audio`` is ``(mono samples, rate, offset)``, ``offset`` being when the audio starts on
    the animation's clock. Returns ``(path, frames written)``.
    """
    from facts.toolkit.curve_resample import resample_clip
    from facts.toolkit.errors import FactsError

    from .video import audio_span, container_of, require_av, write_video

    container_of(path)
    require_av()  # before any rendering
    first = round(start * fps)
    shortest = min(resample_clip(c, fps).n_frames for c in clips)
    if first >= shortest:
        raise FactsError(f"start time {start:g} s is past the end of the take ({shortest / fps:.2f} s)")
    count = shortest - first if seconds is None else min(shortest - first, max(1, round(seconds * fps)))
    sound = None
    if audio is not None:
        samples, rate, offset = audio
        sound = audio_span(samples, rate, first / fps, count / fps, offset)
    frames = face_frames(mesh, clips, captions, fps=fps, first=first, count=count, size=size, smooth=smooth,
                         visemes=visemes)
    return write_video(path, frames, fps, sound, audio[1] if audio is not None else None)
