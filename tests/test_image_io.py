"""PNG and GIF writing: decoded back by hand (zlib, block walk) and by Pillow."""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facts.toolkit.errors import FactsError
from facts.render.image_io import (
    encode_gif,
    encode_png,
    hstack,
    label,
    lzw_encode,
    quantise,
    text_mask,
    vstack,
    write_gif,
    write_png,
)

Image = pytest.importorskip("PIL.Image")


def _decode_png(data: bytes) -> tuple[dict[bytes, list[bytes]], np.ndarray]:
    """Chunks (CRC-checked) and the RGB pixels of an 8-bit RGB PNG using filters 0-2."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    chunks: dict[bytes, list[bytes]] = {}
    at = 8
    while at < len(data):
        (n,) = struct.unpack_from(">I", data, at)
        kind, body = data[at + 4 : at + 8], data[at + 8 : at + 8 + n]
        (crc,) = struct.unpack_from(">I", data, at + 8 + n)
        assert crc == zlib.crc32(kind + body) & 0xFFFFFFFF
        chunks.setdefault(kind, []).append(body)
        at += 12 + n
    w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", chunks[b"IHDR"][0])
    assert (depth, colour, interlace) == (8, 2, 0)
    raw = np.frombuffer(zlib.decompress(b"".join(chunks[b"IDAT"])), dtype=np.uint8).reshape(h, 1 + 3 * w)
    rows = np.zeros((h, 3 * w), dtype=np.uint8)
    for y in range(h):
        kind, line = raw[y, 0], raw[y, 1:]
        prior = rows[y - 1] if y else np.zeros_like(line)
        if kind == 0:
            rows[y] = line
        elif kind == 2:
            rows[y] = line + prior
        elif kind == 1:
            out = line.copy()
            for i in range(3, len(out)):
                out[i] = out[i] + out[i - 3]
            rows[y] = out
        else:
            raise AssertionError(f"filter {kind} not expected")
    return chunks, rows.reshape(h, w, 3)


def _gif_blocks(data: bytes) -> dict:
    """Walk a GIF's block structure: screen size, comments, per-frame delays and rectangles."""
    assert data[:6] == b"GIF89a"
    w, h, packed = struct.unpack_from("<HHB", data, 6)
    at = 13 + (3 * (1 << ((packed & 7) + 1)) if packed & 0x80 else 0)
    info: dict = {"size": (w, h), "delays": [], "rects": [], "comments": [], "loop": False}

    def blocks(at: int) -> tuple[bytes, int]:
        out = b""
        while data[at]:
            out += data[at + 1 : at + 1 + data[at]]
            at += 1 + data[at]
        return out, at + 1

    while data[at] != 0x3B:
        if data[at] == 0x21:
            label = data[at + 1]
            body, at = blocks(at + 2)
            if label == 0xF9:
                info["delays"].append(struct.unpack_from("<H", body, 1)[0])
            elif label == 0xFE:
                info["comments"].append(body)
            elif label == 0xFF:
                info["loop"] = body.startswith(b"NETSCAPE2.0")
        else:
            assert data[at] == 0x2C
            info["rects"].append(struct.unpack_from("<HHHH", data, at + 1))
            _, at = blocks(at + 11)  # 10-byte descriptor, then the LZW minimum code size byte
    assert at == len(data) - 1
    return info


def _pillow_frames(path: Path) -> list[np.ndarray]:
    im = Image.open(path)
    frames = []
    for i in range(im.n_frames):
        im.seek(i)
        frames.append(np.asarray(im.convert("RGB")))
    return frames


def test_png_round_trips_through_zlib_and_pillow(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    path = write_png(tmp_path / "sub" / "a.png", img)
    chunks, pixels = _decode_png(path.read_bytes())
    np.testing.assert_array_equal(pixels, img)
    assert chunks[b"tEXt"][0].startswith(b"Software\x00facts facts.image 1")
    np.testing.assert_array_equal(np.asarray(Image.open(path).convert("RGB")), img)
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["a.png"]  # no temporary left


def test_png_grey_is_expanded_and_bad_arrays_are_refused(tmp_path: Path) -> None:
    grey = np.arange(64, dtype=np.uint8).reshape(8, 8)
    _, pixels = _decode_png(write_png(tmp_path / "g.png", grey).read_bytes())
    assert (pixels == grey[..., None]).all()
    with pytest.raises(ValueError):
        write_png(tmp_path / "f.png", np.zeros((4, 4, 3), dtype=np.float32))
    with pytest.raises(ValueError):
        write_png(tmp_path / "f.png", np.zeros((4, 4, 4), dtype=np.uint8))
    assert not (tmp_path / "f.png").exists()


def test_gif_structure_frames_delays_and_exact_pixels(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    palette = rng.integers(0, 256, (7, 3), dtype=np.uint8)
    frames = palette[rng.integers(0, 7, (5, 40, 60))]
    frames[2] = frames[1]  # an unchanged frame
    frames[3, 10:20, 30:45] = frames[2, 10:20, 30:45] ^ 1  # a small change
    frames[3, :10] = frames[2, :10]
    frames[3, 20:] = frames[2, 20:]
    frames[3, 10:20, :30] = frames[2, 10:20, :30]
    frames[3, 10:20, 45:] = frames[2, 10:20, 45:]
    path = write_gif(tmp_path / "a.gif", frames, fps=30)
    info = _gif_blocks(path.read_bytes())
    assert info["size"] == (60, 40) and info["loop"]
    assert info["comments"] == [b"facts facts.image 1"]
    assert len(info["rects"]) == 5
    assert sum(info["delays"]) == round(5 * 100 / 30) and min(info["delays"]) >= 3
    assert info["rects"][0] == (0, 0, 60, 40)
    assert info["rects"][2] == (0, 0, 1, 1)  # unchanged: a one-pixel patch
    assert info["rects"][3] == (30, 10, 15, 10)  # only the changed rectangle
    got = _pillow_frames(path)
    assert len(got) == 5
    for g, f in zip(got, frames):
        np.testing.assert_array_equal(g, f)


@pytest.mark.parametrize("colours", [2, 4, 200, 256])
def test_lzw_survives_table_resets(tmp_path: Path, colours: int) -> None:
    # noise fills the 4096-entry table many times over, exercising every code width and resets
    rng = np.random.default_rng(colours)
    palette = np.stack([np.arange(colours), np.arange(colours)[::-1], (np.arange(colours) * 7) % 256], axis=1).astype(
        np.uint8
    )
    frames = palette[rng.integers(0, colours, (2, 150, 170))]
    got = _pillow_frames(write_gif(tmp_path / "n.gif", frames, fps=10))
    for g, f in zip(got, frames):
        np.testing.assert_array_equal(g, f)


def test_many_colours_are_median_cut_to_256(tmp_path: Path) -> None:
    y, x = np.mgrid[0:64, 0:96]
    frames = np.stack([np.stack([x * 2 + t, y * 4, (x + y + 10 * t) % 256], axis=-1) for t in range(3)]).astype(
        np.uint8
    )
    palette, index = quantise(frames)
    assert palette.shape == (256, 3) and index.shape == (3, 64, 96)
    err = np.abs(palette[index].astype(int) - frames).mean()
    assert err < 6.0
    got = _pillow_frames(write_gif(tmp_path / "m.gif", frames, fps=12))
    for g, i in zip(got, index):
        np.testing.assert_array_equal(g, palette[i])


def test_quantise_is_exact_for_few_colours() -> None:
    frames = np.zeros((2, 4, 4, 3), dtype=np.uint8)
    frames[1, 1:3, 1:3] = (250, 10, 3)
    palette, index = quantise(frames)
    assert len(palette) == 2
    np.testing.assert_array_equal(palette[index], frames)


def test_lzw_of_nothing_and_one_pixel() -> None:
    # clear (100) then end (101) at 3 bits: 0b101_100 -> 0x2c
    assert lzw_encode(b"", 2) == bytes([0b00101100])
    assert len(lzw_encode(b"\x01", 2)) == 2


def test_gif_frame_rate_limits() -> None:
    frame = np.zeros((2, 2, 3), dtype=np.uint8)
    with pytest.raises(FactsError, match="frame rate"):
        encode_gif([frame], fps=60)
    with pytest.raises(FactsError):
        encode_gif([frame], fps=0)
    with pytest.raises(ValueError):
        encode_gif([], fps=10)


def test_hstack_and_vstack_place_panels() -> None:
    a = np.full((4, 3, 3), 10, np.uint8)
    b = np.full((2, 5, 3), 20, np.uint8)
    h = hstack([a, b], gap=2, fill=(1, 2, 3))
    assert h.shape == (4, 10, 3)
    assert (
        (h[:, :3] == 10).all()
        and (h[:, 3:5] == (1, 2, 3)).all()
        and (h[:2, 5:] == 20).all()
        and (h[2:, 5:] == (1, 2, 3)).all()
    )
    v = vstack([a, b], gap=1)
    assert v.shape == (7, 5, 3)
    assert (v[:4, :3] == 10).all() and (v[4] == 0).all() and (v[5:, :] == 20).all()


def test_text_mask_and_label() -> None:
    mask = text_mask("I-", scale=2)
    assert mask.shape == (14, 24)
    assert mask[:, 4:6].all()  # the I's stem, two pixels wide at scale 2
    assert mask[6:8, 12:22].all() and not mask[:6, 12:].any()  # the dash, in the middle row only
    assert (text_mask("abc") == text_mask("ABC")).all()
    assert (text_mask("\u00e9") == text_mask("?")).all()
    img = np.zeros((20, 30, 3), np.uint8)
    out = label(img, "HI", (2, 3), (200, 100, 50))
    ink = (out == (200, 100, 50)).all(axis=-1)
    assert ink[3:10, 2:13].any() and not ink[:3].any() and not ink[10:].any() and not ink[:, 13:].any()
    assert not img.any()  # the input is left alone
    clipped = label(img, "WWWWWWWW", (25, 15))  # runs off the right and bottom edges
    assert clipped.shape == img.shape and clipped[15:, 25:].any()
    assert not label(img, "X", (40, 40)).any()


@settings(max_examples=25, deadline=None)
@given(
    h=st.integers(1, 40),
    w=st.integers(1, 40),
    n=st.integers(1, 4),
    colours=st.integers(1, 300),
    seed=st.integers(0, 2**32 - 1),
)
def test_gif_and_png_round_trip_property(h: int, w: int, n: int, colours: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    palette = rng.integers(0, 256, (colours, 3), dtype=np.uint8)
    frames = palette[rng.integers(0, colours, (n, h, w))]
    pal, index = quantise(frames)
    im = Image.open(io.BytesIO(encode_gif(frames, fps=24)))
    assert im.n_frames == n
    for i in range(n):
        im.seek(i)
        np.testing.assert_array_equal(np.asarray(im.convert("RGB")), pal[index[i]])
    _, pixels = _decode_png(encode_png(frames[0]))
    np.testing.assert_array_equal(pixels, frames[0])
