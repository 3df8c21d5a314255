"""A small z-buffered triangle rasteriser in numpy, for face previews without a display or GPU.

:class:`View` is an orthographic front camera (x right, y up, +z towards the viewer) fitted to
a set of points; :class:`Renderer` draws triangle meshes through it with Lambert shading
(smooth, from interpolated vertex normals, or flat per triangle). Surfaces seen from behind
(the inside of an open mouth) get a darker ``inside`` colour, so openings read clearly.

Every pixel whose centre lies inside a triangle is a candidate; all candidates of all
triangles are built and depth-resolved at once with array operations (no Python loop over
triangles), so a 256x256 frame of a few thousand triangles takes milliseconds. Output is
deterministic: the same input gives the same bytes. Raises :class:`ValueError` for arrays of
the wrong shape (a programming error, not a user's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RGB = tuple[int, int, int]


@dataclass(frozen=True)
class View:
    """Orthographic front view: image centre at (``cx``, ``cy``), ``scale`` pixels per unit."""

    cx: float
    cy: float
    scale: float
    width: int
    height: int

    @classmethod
    def fit(cls, points: np.ndarray, width: int = 256, height: int | None = None, margin: float = 0.06) -> "View":
        """The view that frames ``points`` [..., 3] (x, y extent) with ``margin`` of the size free on each side."""
        height = width if height is None else height
        if width < 1 or height < 1:
            raise ValueError(f"image size must be positive, got {width}x{height}")
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        lo, hi = pts[:, :2].min(axis=0), pts[:, :2].max(axis=0)
        extent = np.maximum(hi - lo, 1e-12)
        usable = np.array([width, height]) * (1.0 - 2.0 * margin)
        scale = float(np.min(usable / extent))
        centre = (lo + hi) / 2.0
        return cls(float(centre[0]), float(centre[1]), scale, int(width), int(height))

    def project(self, vertices: np.ndarray) -> np.ndarray:
        """Screen coordinates [V, 3]: pixel x, pixel y (down), and depth (mesh z, larger is nearer)."""
        v = np.asarray(vertices, dtype=np.float64)
        out = np.empty_like(v)
        out[:, 0] = self.width / 2.0 + (v[:, 0] - self.cx) * self.scale
        out[:, 1] = self.height / 2.0 - (v[:, 1] - self.cy) * self.scale
        out[:, 2] = v[:, 2]
        return out


@dataclass(frozen=True)
class Style:
    """Colours (RGB 0-255), light direction (towards the light) and shading mode."""

    skin: RGB = (222, 184, 160)
    inside: RGB = (110, 38, 48)
    background: RGB = (30, 34, 42)
    light: tuple[float, float, float] = (-0.35, 0.45, 1.0)
    ambient: float = 0.22
    smooth: bool = True


def _face_normals(v: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unnormalised triangle normals [F, 3] (length = twice the area)."""
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    return np.cross(b - a, c - a)


def _unit(x: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return x / np.where(n > 0, n, 1.0)


class Renderer:
    """Draws one mesh topology (``faces`` [F, 3]) through a :class:`View`.

    ``reference`` [V, 3] (the neutral pose) fixes which way the triangles wind: the outside
    of an open face mask is the side whose normals, summed by area, point at the camera.
    """

    def __init__(self, faces: np.ndarray, view: View, reference: np.ndarray, style: Style = Style()) -> None:
        faces = np.asarray(faces, dtype=np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"faces must be [F, 3], got {faces.shape}")
        self.faces = faces
        self.view = view
        self.style = style
        total_z = _face_normals(np.asarray(reference, dtype=np.float64), faces)[:, 2].sum()
        self._winding = 1.0 if total_z >= 0 else -1.0
        self._light = _unit(np.asarray(style.light, dtype=np.float64))

    def render(self, vertices: np.ndarray) -> np.ndarray:
        """One frame: uint8 [height, width, 3] of the mesh posed at ``vertices`` [V, 3]."""
        v = np.asarray(vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices must be [V, 3], got {v.shape}")
        W, H = self.view.width, self.view.height
        image = np.empty((H, W, 3), dtype=np.uint8)
        image[:] = self.style.background
        hit = self._rasterise(v)
        if hit is None:
            return image
        pix, tri, b0, b1, b2 = hit
        fn = _face_normals(v, self.faces) * self._winding
        front = fn[tri, 2] >= 0
        if self.style.smooth:
            vn = np.zeros_like(v)
            for k in range(3):
                for axis in range(3):
                    vn[:, axis] += np.bincount(self.faces[:, k], weights=fn[:, axis], minlength=len(v))
            vn = _unit(vn)
            f = self.faces[tri]
            n = _unit(b0[:, None] * vn[f[:, 0]] + b1[:, None] * vn[f[:, 1]] + b2[:, None] * vn[f[:, 2]])
        else:
            n = _unit(fn[tri])
        n = np.where(front[:, None], n, -n)
        lambert = np.clip(n @ self._light, 0.0, 1.0)
        intensity = self.style.ambient + (1.0 - self.style.ambient) * lambert
        base = np.where(front[:, None], np.array(self.style.skin, float), np.array(self.style.inside, float))
        colour = np.clip(np.rint(base * intensity[:, None]), 0, 255).astype(np.uint8)
        image.reshape(-1, 3)[pix] = colour
        return image

    def _rasterise(self, v: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """Nearest triangle per covered pixel: (pixel index, triangle, barycentrics b0, b1, b2)."""
        W, H = self.view.width, self.view.height
        p = self.view.project(v)[self.faces]  # [F, 3 corners, xyz]
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        area = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
        # Pixel (i, j) is sampled at its centre (i + 0.5, j + 0.5).
        x0 = np.clip(np.ceil(x.min(axis=1) - 0.5), 0, W).astype(np.int64)
        x1 = np.clip(np.floor(x.max(axis=1) - 0.5), -1, W - 1).astype(np.int64)
        y0 = np.clip(np.ceil(y.min(axis=1) - 0.5), 0, H).astype(np.int64)
        y1 = np.clip(np.floor(y.max(axis=1) - 0.5), -1, H - 1).astype(np.int64)
        nx, ny = x1 - x0 + 1, y1 - y0 + 1
        live = np.flatnonzero((np.abs(area) > 1e-12) & (nx > 0) & (ny > 0))
        if live.size == 0:
            return None
        counts = nx[live] * ny[live]
        tri = np.repeat(live, counts)
        local = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
        width_t = nx[tri]
        px = x0[tri] + local % width_t
        py = y0[tri] + local // width_t
        cx, cy = px + 0.5, py + 0.5
        # Barycentric coordinates of each candidate from its triangle's corners.
        xt, yt, inv = x[tri], y[tri], 1.0 / area[tri]
        b0 = ((xt[:, 1] - cx) * (yt[:, 2] - cy) - (xt[:, 2] - cx) * (yt[:, 1] - cy)) * inv
        b1 = ((xt[:, 2] - cx) * (yt[:, 0] - cy) - (xt[:, 0] - cx) * (yt[:, 2] - cy)) * inv
        b2 = 1.0 - b0 - b1
        eps = -1e-9  # shared edges: both neighbours cover the pixel; depth picks one, no cracks
        inside = (b0 >= eps) & (b1 >= eps) & (b2 >= eps)
        tri, b0, b1, b2 = tri[inside], b0[inside], b1[inside], b2[inside]
        pix = py[inside] * W + px[inside]
        zt = z[tri]
        depth = b0 * zt[:, 0] + b1 * zt[:, 1] + b2 * zt[:, 2]
        # One integer key per candidate, pixel then nearness (31-bit quantised depth): a single
        # integer argsort is several times faster than a lexsort on (pixel, depth).
        near, span = depth.max(), max(float(np.ptp(depth)), 1e-30)
        nearness = np.rint((near - depth) / span * (2**31 - 1)).astype(np.int64)
        order = np.argsort((pix << 32) | nearness)
        pix_sorted = pix[order]
        first = np.ones(len(order), dtype=bool)
        first[1:] = pix_sorted[1:] != pix_sorted[:-1]
        win = order[first]
        return pix[win], tri[win], b0[win], b1[win], b2[win]

    def render_frames(self, frames: np.ndarray) -> np.ndarray:
        """Many frames: uint8 [T, height, width, 3] for ``frames`` [T, V, 3]."""
        return np.stack([self.render(f) for f in frames])
