"""PNG and animated GIF files, comparison strips and captions, encoded by Pillow.

- :func:`write_png` / :func:`encode_png`: 8-bit RGB PNGs (grey input is expanded to RGB).
- :func:`write_gif` / :func:`encode_gif`: a looping animated GIF89a with one palette for the
  whole animation (:func:`quantise`: exact when the frames hold at most 256 colours, else
  Pillow's median cut over all frames, never dithered), so the same frames give the same bytes.
- :func:`hstack` and :func:`vstack` lay panels side by side or in rows, for comparison strips;
  :func:`label` writes a caption in Pillow's built-in font.

Both writers are atomic (:func:`facts.toolkit.atomic.atomic_file`) and tag the file with
``facts`` and a schema version (PNG ``tEXt`` Software / GIF comment). Bad arrays raise
:class:`ValueError`; ``fps`` outside what GIF can express raises :class:`FactsError`.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from functools import cache
from os import PathLike
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont, PngImagePlugin

from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FactsError

SCHEMA = "facts.image"
SCHEMA_VERSION = 1
_TAG = f"facts {SCHEMA} {SCHEMA_VERSION}"
#: GIF delays are whole centiseconds and viewers slow anything under 2 cs down to 10 cs.
MAX_GIF_FPS = 50.0


def _as_rgb(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise ValueError(f"images must be uint8, got {a.dtype}")
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"images must be [height, width, 3] (or [height, width]), got {a.shape}")
    return np.ascontiguousarray(a)


def encode_png(rgb: np.ndarray) -> bytes:
    """The PNG file bytes for ``rgb`` (uint8 [H, W, 3] or grey [H, W])."""
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", _TAG)
    buf = io.BytesIO()
    Image.fromarray(_as_rgb(rgb), "RGB").save(buf, "PNG", pnginfo=info, compress_level=6)
    return buf.getvalue()


def write_png(path: str | PathLike[str], rgb: np.ndarray) -> Path:
    """Write ``rgb`` as a PNG, atomically; return the path."""
    data = encode_png(rgb)
    with atomic_file(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def _frames(frames: Sequence[np.ndarray] | np.ndarray) -> list[np.ndarray]:
    fs = [_as_rgb(f) for f in frames]
    if not fs:
        raise ValueError("an animation needs at least one frame")
    if any(f.shape != fs[0].shape for f in fs):
        raise ValueError("all frames must have the same size")
    return fs


def quantise(frames: Sequence[np.ndarray] | np.ndarray, max_colours: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """One palette for all ``frames``: (palette uint8 [K, 3], indices uint8 [T, H, W]), K <= ``max_colours``.

    Exact when the frames hold at most ``max_colours`` colours (palette in colour order);
    otherwise Pillow's median cut over every frame's pixels, each pixel mapped to its nearest
    palette colour without dithering.
    """
    fs = _frames(frames)
    stack = np.stack(fs)
    packed = (stack[..., 0].astype(np.uint32) << 16) | (stack[..., 1].astype(np.uint32) << 8) | stack[..., 2]
    colours, inverse = np.unique(packed, return_inverse=True)
    if len(colours) <= max_colours:
        palette = np.stack([(colours >> 16) & 255, (colours >> 8) & 255, colours & 255], axis=1).astype(np.uint8)
        return palette, inverse.reshape(packed.shape).astype(np.uint8)
    mosaic = Image.fromarray(stack.reshape(-1, stack.shape[2], 3), "RGB")
    reference = mosaic.quantize(max_colours, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    index = np.asarray(reference, dtype=np.uint8).reshape(stack.shape[:3])
    n = int(index.max()) + 1
    palette = np.asarray(reference.getpalette()[: 3 * n], dtype=np.uint8).reshape(n, 3)
    return palette, index


def _delays(n: int, fps: float) -> list[int]:
    """Per-frame delays in centiseconds that add up to the true times (each at least 2)."""
    ends = np.rint(np.arange(1, n + 1) * 100.0 / fps).astype(np.int64)
    return [max(int(d), 2) for d in np.diff(ends, prepend=0)]


def encode_gif(frames: Sequence[np.ndarray] | np.ndarray, fps: float, loop: bool = True) -> bytes:
    """The bytes of an animated GIF of ``frames`` (uint8 [T, H, W, 3]) at ``fps``.

    Pillow stores each frame after the first as the rectangle that changed, and folds an
    unchanged frame's delay into the frame before it.
    """
    if not (np.isfinite(fps) and 0 < fps <= MAX_GIF_FPS):
        raise FactsError(f"GIF frame rate must be in (0, {MAX_GIF_FPS:g}] frames per second, got {fps!r}")
    fs = _frames(frames)
    if fs[0].shape[0] > 65535 or fs[0].shape[1] > 65535:
        raise ValueError("GIF frames are at most 65535 pixels a side")
    palette, index = quantise(fs)
    flat = palette.reshape(-1).tolist()
    images = []
    for i in index:
        im = Image.fromarray(i, "P")
        im.putpalette(flat)
        images.append(im)
    buf = io.BytesIO()
    options = {"loop": 0} if loop else {}
    images[0].save(buf, "GIF", save_all=True, append_images=images[1:],
                   duration=[10 * d for d in _delays(len(fs), fps)],
                   disposal=1, optimize=False, comment=_TAG, **options)
    return buf.getvalue()


def write_gif(
    path: str | PathLike[str], frames: Sequence[np.ndarray] | np.ndarray, fps: float, loop: bool = True
) -> Path:
    """Write ``frames`` as a (looping) animated GIF at ``fps``, atomically; return the path."""
    data = encode_gif(frames, fps, loop)
    with atomic_file(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def hstack(images: Sequence[np.ndarray], gap: int = 4, fill: tuple[int, int, int] = (0, 0, 0)) -> np.ndarray:
    """Images side by side, top-aligned, ``gap`` pixels of ``fill`` between them."""
    imgs = [_as_rgb(i) for i in images]
    if not imgs:
        raise ValueError("nothing to stack")
    h = max(i.shape[0] for i in imgs)
    w = sum(i.shape[1] for i in imgs) + gap * (len(imgs) - 1)
    out = np.empty((h, w, 3), dtype=np.uint8)
    out[:] = fill
    x = 0
    for i in imgs:
        out[: i.shape[0], x : x + i.shape[1]] = i
        x += i.shape[1] + gap
    return out


def vstack(images: Sequence[np.ndarray], gap: int = 4, fill: tuple[int, int, int] = (0, 0, 0)) -> np.ndarray:
    """Images one above another, left-aligned, ``gap`` pixels of ``fill`` between them."""
    return np.ascontiguousarray(hstack([np.swapaxes(_as_rgb(i), 0, 1) for i in images], gap, fill).swapaxes(0, 1))


@cache
def _font(scale: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    return ImageFont.load_default(size=9 * scale)


def text_size(text: str, scale: int = 1) -> tuple[int, int]:
    """(width, height) in pixels that :func:`label` draws ``text`` in at ``scale``."""
    if scale < 1:
        raise ValueError("scale must be at least 1")
    left, top, right, bottom = _font(scale).getbbox(text or " ")
    return int(right), int(bottom)


def label(
    image: np.ndarray,
    text: str,
    at: tuple[int, int] = (3, 3),
    colour: tuple[int, int, int] = (255, 255, 255),
    scale: int = 1,
) -> np.ndarray:
    """A copy of ``image`` with ``text`` drawn from ``at`` = (x, y), its top-left; clipped at the edges."""
    if scale < 1:
        raise ValueError("scale must be at least 1")
    im = Image.fromarray(_as_rgb(image), "RGB")
    ImageDraw.Draw(im).text(at, text, fill=tuple(colour), font=_font(scale))
    return np.asarray(im).copy()
