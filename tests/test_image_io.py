"""PNG/GIF writing through Pillow: exact pixels, one palette, tags, frame delays, captions, stable bytes."""

from __future__ import annotations

import io
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from facts.render.image_io import (
    encode_gif,
    encode_png,
    hstack,
    label,
    quantise,
    text_size,
    vstack,
    write_gif,
    write_png,
)
from facts.toolkit.errors import FactsError


def _png_pixels(data: bytes) -> tuple[dict, np.ndarray]:
    im = Image.open(io.BytesIO(data))
    assert im.format == "PNG" and im.mode == "RGB"
    return im.info, np.asarray(im)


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
            local = data[at + 9]
            table = 3 * (1 << ((local & 7) + 1)) if local & 0x80 else 0
            _, at = blocks(at + 11 + table)  # descriptor, local colour table, then the LZW code size byte
    assert at == len(data) - 1
    return info


def _pillow_frames(path: Path) -> list[np.ndarray]:
    im = Image.open(path)
    frames = []
    for i in range(im.n_frames):
        im.seek(i)
        frames.append(np.asarray(im.convert("RGB")))
    return frames


def test_png_round_trips_through_pillow_with_its_tag(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    path = write_png(tmp_path / "sub" / "a.png", img)
    info, pixels = _png_pixels(path.read_bytes())
    np.testing.assert_array_equal(pixels, img)
    assert info["Software"] == "facts facts.image 1"
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["a.png"]  # no temporary left


def test_png_grey_is_expanded_and_bad_arrays_are_refused(tmp_path: Path) -> None:
    grey = np.arange(64, dtype=np.uint8).reshape(8, 8)
    _, pixels = _png_pixels(write_png(tmp_path / "g.png", grey).read_bytes())
    assert (pixels == grey[..., None]).all()
    with pytest.raises(ValueError):
        write_png(tmp_path / "f.png", np.zeros((4, 4, 3), dtype=np.float32))
    with pytest.raises(ValueError):
        write_png(tmp_path / "f.png", np.zeros((4, 4, 4), dtype=np.uint8))
    assert not (tmp_path / "f.png").exists()


def test_same_frames_give_the_same_bytes() -> None:
    rng = np.random.default_rng(5)
    frames = rng.integers(0, 256, (3, 30, 40, 3), dtype=np.uint8)  # > 256 colours: median cut
    assert encode_gif(frames, fps=20) == encode_gif(frames.copy(), fps=20)
    assert encode_png(frames[0]) == encode_png(frames[0].copy())


def test_gif_structure_frames_delays_and_exact_pixels(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    palette = rng.integers(0, 256, (7, 3), dtype=np.uint8)
    frames = palette[rng.integers(0, 7, (5, 40, 60))]
    frames[2] = frames[1]  # an unchanged frame: its delay is folded into the frame before
    frames[3] = frames[2]
    frames[3, 10:20, 30:45] = frames[2, 10:20, 30:45] ^ 1  # a small change
    path = write_gif(tmp_path / "a.gif", frames, fps=30)
    info = _gif_blocks(path.read_bytes())
    assert info["size"] == (60, 40) and info["loop"]
    assert info["comments"] == [b"facts facts.image 1"]
    assert len(info["rects"]) == 4
    assert sum(info["delays"]) == round(5 * 100 / 30) and min(info["delays"]) >= 3
    assert info["rects"][0] == (0, 0, 60, 40)
    assert info["rects"][2] == (30, 10, 15, 10)  # only the changed rectangle
    got = _pillow_frames(path)
    for g, f in zip(got, frames[[0, 1, 3, 4]]):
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


def test_label_draws_inside_its_box_and_clips() -> None:
    img = np.zeros((30, 80, 3), np.uint8)
    w, h = text_size("HI", 1)
    assert 0 < w < 30 and 0 < h < 20 and text_size("HI", 2)[0] > w
    out = label(img, "HI", (2, 3), (200, 100, 50))
    ink = out.any(axis=-1)
    assert ink[3 : 3 + h, 2 : 2 + w].any() and not ink[:, 2 + w + 1 :].any() and not ink[3 + h + 1 :].any()
    assert (out[ink].max(axis=0) <= (200, 100, 50)).all()
    assert not img.any()  # the input is left alone
    clipped = label(img, "WWWWWWWWWWWW", (70, 25))  # runs off the right and bottom edges
    assert clipped.shape == img.shape and clipped[25:, 70:].any()
    assert not label(img, "X", (90, 40)).any()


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
    shown = [i for i in range(n) if i == 0 or not np.array_equal(index[i], index[i - 1])]
    assert im.n_frames == len(shown)
    for k, i in enumerate(shown):
        im.seek(k)
        np.testing.assert_array_equal(np.asarray(im.convert("RGB")), pal[index[i]])
    _, pixels = _png_pixels(encode_png(frames[0]))
    np.testing.assert_array_equal(pixels, frames[0])
