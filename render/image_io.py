"""PNG and animated GIF writing with only the standard library and numpy (no Pillow needed).

- :func:`write_png` writes 8-bit RGB (or grey) PNGs: rows "up"-filtered, zlib-compressed.
- :func:`write_gif` writes a looping animated GIF89a: one palette of at most 256 colours for
  the whole animation (:func:`quantise`: exact when the frames hold at most 256 colours, else a
  count-weighted median cut over 15-bit colour cells), each frame after the first stored as the
  rectangle that changed since the previous one, compressed by :func:`lzw_encode`.
- :func:`hstack` and :func:`vstack` lay panels side by side or in rows, for comparison strips;
  :func:`label` writes a caption in a built-in 5x7 bitmap font (:func:`text_mask`).

Both writers are atomic (:func:`facts.toolkit.atomic.atomic_file`) and tag the file with
``facts`` and a schema version (PNG ``tEXt`` / GIF comment). Bad arrays raise
:class:`ValueError`; ``fps`` outside what GIF can express raises :class:`FactsError`.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence
from os import PathLike
from pathlib import Path

import numpy as np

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


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def encode_png(rgb: np.ndarray) -> bytes:
    """The PNG file bytes for ``rgb`` (uint8 [H, W, 3] or grey [H, W])."""
    a = _as_rgb(rgb)
    h, w, _ = a.shape
    rows = a.reshape(h, w * 3)
    # Filter type 2 ("up"): each row minus the row above, modulo 256; renders compress well.
    up = np.empty_like(rows)
    up[0] = rows[0]
    up[1:] = rows[1:] - rows[:-1]
    raw = np.concatenate([np.full((h, 1), 2, dtype=np.uint8), up], axis=1).tobytes()
    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return b"".join(
        [
            b"\x89PNG\r\n\x1a\n",
            _png_chunk(b"IHDR", header),
            _png_chunk(b"tEXt", b"Software\x00" + _TAG.encode("ascii")),
            _png_chunk(b"IDAT", zlib.compress(raw, 6)),
            _png_chunk(b"IEND", b""),
        ]
    )


def write_png(path: str | PathLike[str], rgb: np.ndarray) -> Path:
    """Write ``rgb`` as a PNG, atomically; return the path."""
    data = encode_png(rgb)
    with atomic_file(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def _median_cut(colours: np.ndarray, weights: np.ndarray, n: int) -> list[np.ndarray]:
    """Split colour cells into at most ``n`` boxes; returns each box's cell indices.

    The box split next is the one whose longest side times its pixel count is largest, cut
    at its weighted median along that side.
    """

    def scored(box: np.ndarray) -> tuple[float, int, np.ndarray]:
        if len(box) < 2:
            return 0.0, 0, box
        span = colours[box].max(axis=0) - colours[box].min(axis=0)
        axis = int(np.argmax(span))
        return float(span[axis]) * float(weights[box].sum()), axis, box

    boxes = [scored(np.arange(len(colours)))]
    while len(boxes) < n:
        best = max(range(len(boxes)), key=lambda i: boxes[i][0])
        score, axis, box = boxes[best]
        if score <= 0:
            break
        box = box[np.argsort(colours[box, axis], kind="stable")]
        cum = np.cumsum(weights[box])
        cut = min(max(int(np.searchsorted(cum, cum[-1] / 2.0)) + 1, 1), len(box) - 1)
        boxes[best : best + 1] = [scored(box[:cut]), scored(box[cut:])]
    return [box for _, _, box in boxes]


def _frames(frames: Sequence[np.ndarray] | np.ndarray) -> list[np.ndarray]:
    """Frames as a list of same-shaped uint8 [H, W, 3] arrays (grey expanded)."""
    out = [_as_rgb(f) for f in frames]
    if not out:
        raise ValueError("no frames")
    if any(f.shape != out[0].shape for f in out):
        raise ValueError("frames must all have the same size")
    return out


def _cells(f: np.ndarray) -> np.ndarray:
    """15-bit colour cell (5 bits a channel) of each pixel, uint16 [H, W]."""
    r, g, b = (f[..., k].astype(np.uint16) >> 3 for k in range(3))
    return (r << 10) | (g << 5) | b


def _packed(f: np.ndarray) -> np.ndarray:
    """24-bit colour of each pixel, uint32 [H, W]."""
    r, g, b = (f[..., k].astype(np.uint32) for k in range(3))
    return (r << 16) | (g << 8) | b


def quantise(frames: Sequence[np.ndarray] | np.ndarray, max_colours: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """One palette for all ``frames`` (uint8 [H, W, 3] each): (palette [P, 3] uint8, indices [T, H, W] uint8).

    Exact when the frames hold at most ``max_colours`` colours; otherwise a median cut over
    15-bit colour cells weighted by pixel count, each pixel mapped to the palette entry nearest
    its cell's mean colour. Works frame by frame, so memory beyond the input is the indices.
    """
    fs = _frames(frames)
    if not 2 <= max_colours <= 256:
        raise ValueError("max_colours must be 2..256")
    n_cells = 1 << 15
    counts = np.zeros(n_cells, dtype=np.int64)
    for f in fs:
        counts += np.bincount(_cells(f).ravel(), minlength=n_cells)
    occupied = np.flatnonzero(counts)
    if len(occupied) <= max_colours:
        uniq = np.zeros(0, dtype=np.uint32)
        for f in fs:
            uniq = np.union1d(uniq, np.unique(_packed(f)))
            if len(uniq) > max_colours:
                break
        if len(uniq) <= max_colours:
            palette = np.stack([uniq >> 16, (uniq >> 8) & 255, uniq & 255], axis=1).astype(np.uint8)
            return palette, np.stack([np.searchsorted(uniq, _packed(f)).astype(np.uint8) for f in fs])
    sums = np.zeros((n_cells, 3), dtype=np.float64)
    for f in fs:
        cell = _cells(f).ravel()
        for k in range(3):
            sums[:, k] += np.bincount(cell, weights=f[..., k].ravel(), minlength=n_cells)
    means = sums[occupied] / counts[occupied, None]
    weights = counts[occupied].astype(np.float64)
    boxes = _median_cut(means, weights, max_colours)
    palette = np.stack([(means[b] * weights[b, None]).sum(axis=0) / weights[b].sum() for b in boxes])
    nearest = np.empty(len(occupied), dtype=np.int64)
    for s in range(0, len(occupied), 4096):
        d = ((means[s : s + 4096, None, :] - palette[None]) ** 2).sum(axis=-1)
        nearest[s : s + 4096] = np.argmin(d, axis=1)
    lut = np.zeros(n_cells, dtype=np.uint8)
    lut[occupied] = nearest
    return np.clip(np.rint(palette), 0, 255).astype(np.uint8), np.stack([lut[_cells(f)] for f in fs])


def lzw_encode(indices: bytes, min_code_size: int) -> bytes:
    """GIF's variable-width LZW (codes 3..12 bits, LSB first) of palette ``indices``.

    Starts with a clear code, emits a clear code and starts over whenever the 4096-entry table
    fills, and ends with the end-of-information code. Returns the packed bytes, not yet split
    into the GIF's 255-byte sub-blocks.
    """
    if not 2 <= min_code_size <= 8:
        raise ValueError("min_code_size must be 2..8")
    clear, end = 1 << min_code_size, (1 << min_code_size) + 1
    width, next_code = min_code_size + 1, end + 1
    codes: list[int] = [clear]
    widths: list[int] = [width]
    if indices:
        table: dict[int, int] = {}
        prefix = indices[0]
        for k in indices[1:]:
            key = (prefix << 8) | k
            code = table.get(key)
            if code is not None:
                prefix = code
                continue
            codes.append(prefix)
            widths.append(width)
            if next_code < 4096:
                table[key] = next_code
                next_code += 1
                # The decoder adds its entry one code later, so it widens when ours passes 2**width.
                if next_code > (1 << width) and width < 12:
                    width += 1
            else:
                codes.append(clear)
                widths.append(width)
                table.clear()
                width, next_code = min_code_size + 1, end + 1
            prefix = k
        codes.append(prefix)
        widths.append(width)
    codes.append(end)
    widths.append(width)
    c = np.asarray(codes, dtype=np.int64)
    w = np.asarray(widths, dtype=np.int64)
    offsets = np.repeat(np.cumsum(w) - w, w)
    bit = np.arange(int(w.sum())) - offsets
    bits = ((np.repeat(c, w) >> bit) & 1).astype(np.uint8)
    return np.packbits(bits, bitorder="little").tobytes()


def _sub_blocks(data: bytes) -> bytes:
    parts = [bytes([len(data[i : i + 255])]) + data[i : i + 255] for i in range(0, len(data), 255)]
    return b"".join(parts) + b"\x00"


def _delays(n: int, fps: float) -> list[int]:
    """Per-frame delays in centiseconds that add up to the true times (each at least 2)."""
    ends = np.rint(np.arange(1, n + 1) * 100.0 / fps).astype(np.int64)
    return [max(int(d), 2) for d in np.diff(ends, prepend=0)]


def encode_gif(frames: Sequence[np.ndarray] | np.ndarray, fps: float, loop: bool = True) -> bytes:
    """The bytes of an animated GIF of ``frames`` (uint8 [T, H, W, 3]) at ``fps``."""
    if not (np.isfinite(fps) and 0 < fps <= MAX_GIF_FPS):
        raise FactsError(f"GIF frame rate must be in (0, {MAX_GIF_FPS:g}] frames per second, got {fps!r}")
    fs = _frames(frames)
    t, (h, w, _) = len(fs), fs[0].shape
    if h > 65535 or w > 65535:
        raise ValueError("GIF frames are at most 65535 pixels a side")
    palette, index = quantise(fs)
    bits = max(1, int(np.ceil(np.log2(max(len(palette), 2)))))
    table = np.zeros((1 << bits, 3), dtype=np.uint8)
    table[: len(palette)] = palette
    min_code = max(2, bits)
    out = [
        b"GIF89a",
        struct.pack("<HHBBB", w, h, 0x80 | 0x70 | (bits - 1), 0, 0),
        table.tobytes(),
        b"\x21\xfe" + _sub_blocks(_TAG.encode("ascii")),
    ]
    if loop:
        out.append(b"\x21\xff\x0bNETSCAPE2.0\x03\x01" + struct.pack("<H", 0) + b"\x00")
    for i, delay in enumerate(_delays(t, fps)):
        if i == 0:
            top, left, bottom, right = 0, 0, h, w
        else:
            changed = index[i] != index[i - 1]
            rows, cols = np.flatnonzero(changed.any(axis=1)), np.flatnonzero(changed.any(axis=0))
            if rows.size:
                top, bottom, left, right = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
            else:  # unchanged frame: a 1-pixel patch keeps the frame (and its delay)
                top, bottom, left, right = 0, 1, 0, 1
        patch = np.ascontiguousarray(index[i, top:bottom, left:right]).tobytes()
        # Disposal 1 (leave in place): later patches draw over the frame before.
        out.append(b"\x21\xf9\x04" + struct.pack("<BHBB", 1 << 2, delay, 0, 0))
        out.append(b"\x2c" + struct.pack("<HHHHB", left, top, right - left, bottom - top, 0))
        out.append(bytes([min_code]) + _sub_blocks(lzw_encode(patch, min_code)))
    out.append(b"\x3b")
    return b"".join(out)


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


# A 5x7 bitmap font (rows top to bottom, 1 = ink) for panel labels; lower case is drawn upper.
_FONT_ROWS = {
    "A": "01110 10001 10001 11111 10001 10001 10001",
    "B": "11110 10001 10001 11110 10001 10001 11110",
    "C": "01110 10001 10000 10000 10000 10001 01110",
    "D": "11110 10001 10001 10001 10001 10001 11110",
    "E": "11111 10000 10000 11110 10000 10000 11111",
    "F": "11111 10000 10000 11110 10000 10000 10000",
    "G": "01110 10001 10000 10111 10001 10001 01111",
    "H": "10001 10001 10001 11111 10001 10001 10001",
    "I": "01110 00100 00100 00100 00100 00100 01110",
    "J": "00111 00010 00010 00010 00010 10010 01100",
    "K": "10001 10010 10100 11000 10100 10010 10001",
    "L": "10000 10000 10000 10000 10000 10000 11111",
    "M": "10001 11011 10101 10101 10001 10001 10001",
    "N": "10001 10001 11001 10101 10011 10001 10001",
    "O": "01110 10001 10001 10001 10001 10001 01110",
    "P": "11110 10001 10001 11110 10000 10000 10000",
    "Q": "01110 10001 10001 10001 10101 10010 01101",
    "R": "11110 10001 10001 11110 10100 10010 10001",
    "S": "01111 10000 10000 01110 00001 00001 11110",
    "T": "11111 00100 00100 00100 00100 00100 00100",
    "U": "10001 10001 10001 10001 10001 10001 01110",
    "V": "10001 10001 10001 10001 10001 01010 00100",
    "W": "10001 10001 10001 10101 10101 10101 01010",
    "X": "10001 10001 01010 00100 01010 10001 10001",
    "Y": "10001 10001 01010 00100 00100 00100 00100",
    "Z": "11111 00001 00010 00100 01000 10000 11111",
    "0": "01110 10001 10011 10101 11001 10001 01110",
    "1": "00100 01100 00100 00100 00100 00100 01110",
    "2": "01110 10001 00001 00010 00100 01000 11111",
    "3": "11111 00010 00100 00010 00001 10001 01110",
    "4": "00010 00110 01010 10010 11111 00010 00010",
    "5": "11111 10000 11110 00001 00001 10001 01110",
    "6": "00110 01000 10000 11110 10001 10001 01110",
    "7": "11111 00001 00010 00100 01000 01000 01000",
    "8": "01110 10001 10001 01110 10001 10001 01110",
    "9": "01110 10001 10001 01111 00001 00010 01100",
    " ": "00000 00000 00000 00000 00000 00000 00000",
    ".": "00000 00000 00000 00000 00000 01100 01100",
    "-": "00000 00000 00000 11111 00000 00000 00000",
    "_": "00000 00000 00000 00000 00000 00000 11111",
    ":": "00000 01100 01100 00000 01100 01100 00000",
    "/": "00001 00001 00010 00100 01000 10000 10000",
    "(": "00010 00100 01000 01000 01000 00100 00010",
    ")": "01000 00100 00010 00010 00010 00100 01000",
    "=": "00000 00000 11111 00000 11111 00000 00000",
    "+": "00000 00100 00100 11111 00100 00100 00000",
    "?": "01110 10001 00001 00010 00100 00000 00100",
}
_FONT = {ch: np.array([[c == "1" for c in row] for row in rows.split()]) for ch, rows in _FONT_ROWS.items()}


def text_mask(text: str, scale: int = 1) -> np.ndarray:
    """Ink of ``text`` in the built-in 5x7 font: bool [7 * scale, 6 * len * scale] (unknown characters: ``?``)."""
    if scale < 1:
        raise ValueError("scale must be at least 1")
    gap = np.zeros((7, 1), dtype=bool)
    glyphs = [np.hstack([_FONT.get(ch, _FONT["?"]), gap]) for ch in text.upper()]
    mask = np.hstack(glyphs) if glyphs else np.zeros((7, 0), dtype=bool)
    return np.repeat(np.repeat(mask, scale, axis=0), scale, axis=1)


def label(
    image: np.ndarray,
    text: str,
    at: tuple[int, int] = (3, 3),
    colour: tuple[int, int, int] = (255, 255, 255),
    scale: int = 1,
) -> np.ndarray:
    """A copy of ``image`` with ``text`` drawn from ``at`` = (x, y), its top-left; clipped at the edges."""
    out = _as_rgb(image).copy()
    mask = text_mask(text, scale)
    x, y = at
    h, w = out.shape[:2]
    if x >= w or y >= h or x + mask.shape[1] <= 0 or y + mask.shape[0] <= 0:
        return out
    mx0, my0 = max(0, -x), max(0, -y)
    mx1, my1 = min(mask.shape[1], w - x), min(mask.shape[0], h - y)
    region = out[y + my0 : y + my1, x + mx0 : x + mx1]
    region[mask[my0:my1, mx0:mx1]] = colour
    return out
