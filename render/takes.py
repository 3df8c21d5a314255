"""Faces of takes in memory: :func:`render_takes` poses a blendshape mesh with clips and renders
the panels side by side on one camera, captioned with each take's name and the time.

Offers :func:`render_takes`; raises :class:`~facts.toolkit.errors.FactsError` for a span past
the end of a take or a clip that drives no blendshape.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from facts.toolkit.clip import Clip
from facts.toolkit.errors import FactsError

from .blendshape_mesh import BlendshapeMesh
from .image_io import label, text_size
from .raster import Renderer, Style, View


def _caption(panel: np.ndarray, name: str, seconds: float | None) -> np.ndarray:
    """``panel`` with the take's name at the top and, if given, the time at the bottom."""
    scale = max(1, panel.shape[1] // 160)
    while len(name) > 1 and text_size(name, scale)[0] > panel.shape[1] - 6:
        name = name[:-1]
    out = label(panel, name, (3, 3), (235, 235, 235), scale)
    if seconds is not None:
        stamp = f"{seconds:.2f} s"
        out = label(out, stamp, (3, panel.shape[0] - 3 - text_size(stamp, scale)[1]), (235, 235, 235), scale)
    return out


def render_takes(
    mesh: BlendshapeMesh,
    clips: Sequence[Clip],
    labels: Sequence[str],
    *,
    fps: float = 30.0,
    start: float = 0.0,
    seconds: float = 4.0,
    size: int = 256,
    smooth: bool = True,
    captions: bool = True,
) -> np.ndarray:
    """Render ``clips`` on ``mesh`` over the same span: uint8 [frames, len(clips), size, size, 3].

    Each clip is resampled to ``fps``; the span starts at ``start`` seconds and lasts
    ``seconds`` (or up to the end of the shortest clip). All panels share one camera, framed
    on the mesh with every blendshape at full weight so no pose leaves the picture. With
    ``captions`` each panel carries its label and the first also the time. Raises
    :class:`FactsError` when ``start`` is past the end or a clip drives no blendshape.
    """
    from facts.toolkit.curve_resample import resample_clip
    from facts.toolkit.progress import Progress

    clips = [resample_clip(c, fps) for c in clips]
    first = round(start * fps)
    shortest = min(c.n_frames for c in clips)
    if first >= shortest:
        raise FactsError(f"start time {start:g} s is past the end of the take ({shortest / fps:.2f} s)")
    last = min(shortest, first + max(1, round(seconds * fps)))
    poses = [mesh.apply(c.values[first:last], c.names, c.source) for c in clips]
    view = View.fit(np.concatenate([mesh.neutral[None], mesh.neutral + mesh.deltas]), size)
    renderer = Renderer(mesh.faces, view, mesh.neutral, Style(smooth=smooth))
    out = np.empty((last - first, len(clips), size, size, 3), dtype=np.uint8)
    with Progress(len(out), "rendering", "frame") as bar:
        for i in range(len(out)):
            for k, pose in enumerate(poses):
                panel = renderer.render(pose[i])
                out[i, k] = _caption(panel, labels[k], (first + i) / fps if k == 0 else None) if captions else panel
            bar.update()
    return out
