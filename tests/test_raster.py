"""The numpy rasteriser: coverage without cracks, depth order, facing, determinism, the face."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from facts.render.blendshape_mesh import BlendshapeMesh
from facts.render.raster import Renderer, Style, View

BG = Style().background


def _quad(z: float, half: float = 1.0, flip: bool = False) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]], dtype=np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    return v, (f[:, ::-1] if flip else f)


def _is_bg(img: np.ndarray) -> np.ndarray:
    return (img == np.array(BG, dtype=np.uint8)).all(axis=-1)


def test_view_fit_keeps_points_inside_with_margin() -> None:
    pts = np.array([[-1.0, -2.0, 0.0], [3.0, 2.0, 1.0]])
    view = View.fit(pts, 100, 80, margin=0.1)
    s = view.project(pts)
    assert s[:, 0].min() >= 10 - 1e-9 and s[:, 0].max() <= 90 + 1e-9
    assert s[:, 1].min() >= 8 - 1e-9 and s[:, 1].max() <= 72 + 1e-9
    assert s[0, 1] > s[1, 1]  # y up in the mesh is down the image


def test_full_screen_quad_covers_every_pixel_without_cracks() -> None:
    v, f = _quad(0.0)
    view = View(0.0, 0.0, 32.0, 64, 64)  # the quad spans exactly the 64x64 image
    img = Renderer(f, view, v, Style(smooth=False)).render(v)
    assert not _is_bg(img).any()
    assert len(np.unique(img.reshape(-1, 3), axis=0)) == 1  # flat, one plane, one colour


def test_nearer_surface_wins_whatever_the_triangle_order() -> None:
    back, f = _quad(0.0)
    front, _ = _quad(0.5, half=0.5)
    v = np.concatenate([back, front])
    faces_a = np.concatenate([f, f + 4])
    faces_b = faces_a[::-1].copy()
    view = View(0.0, 0.0, 16.0, 32, 32)
    style = Style(smooth=False, light=(0.0, 0.0, 1.0), ambient=0.0)
    for faces in (faces_a, faces_b):
        img = Renderer(faces, view, v, style).render(v)
        assert (img[16, 16] == img[0, 0]).all()  # both planes face the light: same colour
        assert not _is_bg(img).any()
    # tilt the front quad so its shade differs, then check it is the one seen in the middle
    v2 = v.copy()
    v2[4:, 2] += v2[4:, 0] * 0.5
    for faces in (faces_a, faces_b):
        img = Renderer(faces, view, v, style).render(v2)
        assert not (img[16, 16] == img[1, 1]).all()
        assert (img[1, 1] == img[30, 30]).all()


def test_surfaces_seen_from_behind_get_the_inside_colour() -> None:
    big, f = _quad(0.0)
    small, fs = _quad(0.5, half=0.3, flip=True)
    v = np.concatenate([big, small])
    faces = np.concatenate([f, fs + 4])
    img = Renderer(faces, View(0.0, 0.0, 16.0, 32, 32), v).render(v)
    centre, edge = img[16, 16].astype(int), img[1, 1].astype(int)
    style = Style()
    # the inside colour is dark red: red well above green; the skin is not
    assert centre[0] > 1.5 * max(centre[1], 1) and centre.sum() < edge.sum()
    assert abs(edge[0] / max(edge[1], 1) - style.skin[0] / style.skin[1]) < 0.1


def test_empty_view_is_all_background() -> None:
    v, f = _quad(0.0)
    img = Renderer(f, View(100.0, 100.0, 10.0, 16, 8), v).render(v)
    assert img.shape == (8, 16, 3) and _is_bg(img).all()


@pytest.fixture(scope="module")
def face(samples: Path) -> tuple[BlendshapeMesh, Renderer]:
    mesh = BlendshapeMesh.load(samples / "meshes" / "arkit-said")
    view = View.fit(np.concatenate([mesh.neutral[None], mesh.neutral + mesh.deltas]), 128)
    return mesh, Renderer(mesh.faces, view, mesh.neutral)


def test_face_render_is_deterministic_with_background_around(face: tuple[BlendshapeMesh, Renderer]) -> None:
    mesh, r = face
    a, b = r.render(mesh.neutral), r.render(mesh.neutral.copy())
    assert a.dtype == np.uint8 and a.shape == (128, 128, 3)
    assert a.tobytes() == b.tobytes()
    bg = _is_bg(a)
    assert bg[0].all() and bg[-1].all() and bg[:, 0].all() and bg[:, -1].all()
    assert 0.25 < (~bg).mean() < 0.8


def test_jaw_open_changes_the_mouth_not_the_forehead(face: tuple[BlendshapeMesh, Renderer]) -> None:
    mesh, r = face
    frames = r.render_frames(mesh.apply(np.array([[0.0], [1.0]], np.float32), ["jawOpen"]))
    assert frames.shape == (2, 128, 128, 3)
    upper, lower, _ = mesh.lip_pair
    px, py = r.view.project(mesh.neutral[[upper, lower]]).mean(axis=0)[:2].astype(int)
    mouth = (slice(py - 6, py + 12), slice(px - 8, px + 8))
    changed = (frames[0][mouth] != frames[1][mouth]).any(axis=-1)
    assert changed.mean() > 0.3
    # closed lips are skin; the open mouth (this mesh has no inner mouth) shows the background
    assert not _is_bg(frames[0][py - 1 : py + 2, px]).any()
    assert _is_bg(frames[1][py + 2 : py + 8, px]).all()
    top = r.view.project(mesh.neutral)[:, 1].min().astype(int)
    forehead = (slice(top + 2, top + 20), slice(px - 15, px + 15))
    assert (frames[0][forehead] == frames[1][forehead]).all()


def test_flat_and_smooth_shading_differ_but_cover_the_same_pixels(face: tuple[BlendshapeMesh, Renderer]) -> None:
    mesh, r = face
    flat = Renderer(mesh.faces, r.view, mesh.neutral, Style(smooth=False)).render(mesh.neutral)
    smooth = r.render(mesh.neutral)
    assert (_is_bg(flat) == _is_bg(smooth)).all()
    assert (flat != smooth).any()


def test_bad_shapes_raise_value_error() -> None:
    v, f = _quad(0.0)
    r = Renderer(f, View(0.0, 0.0, 1.0, 8, 8), v)
    with pytest.raises(ValueError):
        r.render(v[:, :2])
    with pytest.raises(ValueError):
        Renderer(f[:, :2], View(0.0, 0.0, 1.0, 8, 8), v)
