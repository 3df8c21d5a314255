"""``facts preview``: render takes on a blendshape face, side by side, as a GIF or a PNG strip.

The rendering itself is :func:`facts.render.takes.render_takes`; this module reads the takes,
checks the options and writes the files.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

NAME = "preview"
HELP = "render a take (and its transferred version) on a face mesh as a GIF or PNG strip"
DESCRIPTION = """\
Pose a blendshape face mesh with each frame of a take and render it (software rasteriser,
no display or GPU needed). With two takes the panels are side by side, SOURCE on the left
and TRANSFERRED on the right, on the same camera and frames, so lip closures and openings
can be compared. Controls match the mesh's blendshapes by name, ignoring case (Live Link
Face's JawOpen drives jawOpen); controls without a blendshape (head rotations) are ignored.

The default mesh is the bundled ARKit face (samples/meshes/arkit-said, Apache-2.0); --mesh
takes any folder with Neutral.obj plus one OBJ per blendshape in the same vertex order.

Outputs: -o FILE.gif (an animated GIF at --fps, at most 50) and/or --png-strip FILE.png
(--strip-frames frames evenly spaced over the span, one row per take). With neither,
preview.gif is written.

examples:
  facts preview samples/livelinkface/S07-001.csv -o s07.gif --start 2 --seconds 3
  facts preview take.csv transferred.npz -o compare.gif --size 320 --png-strip compare.png
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``facts preview``."""
    p.add_argument("source", type=Path, metavar="SOURCE", help="the take to show (any clip format)")
    p.add_argument("transferred", type=Path, nargs="?", metavar="TRANSFERRED", help="a second take shown to the right")
    p.add_argument("--mesh", type=Path, default=None, help="blendshape mesh folder (default: the bundled ARKit face)")
    p.add_argument(
        "-o", "--output", type=Path, default=None, help="animated GIF to write (default preview.gif unless --png-strip)"
    )
    p.add_argument("--png-strip", type=Path, default=None, help="also (or only) write a PNG strip of sampled frames")
    p.add_argument("--strip-frames", type=int, default=8, help="frames in the PNG strip (default 8)")
    p.add_argument("--start", type=float, default=0.0, help="first second to show (default 0)")
    p.add_argument("--seconds", type=float, default=4.0, help="how many seconds to show (default 4)")
    p.add_argument("--fps", type=float, default=30.0, help="frames per second rendered (default 30, at most 50)")
    p.add_argument("--size", type=int, default=256, help="panel width and height in pixels (default 256)")
    p.add_argument("--flat", action="store_true", help="flat shading per triangle instead of smooth")
    p.add_argument("--no-labels", action="store_true", help="leave out the take names and frame times")


def _check_args(args: argparse.Namespace) -> None:
    from facts.toolkit.errors import FactsError
    from facts.render.image_io import MAX_GIF_FPS

    if not args.seconds > 0:
        raise FactsError(f"--seconds must be a positive number of seconds, got {args.seconds:g}")
    if not args.start >= 0:
        raise FactsError(f"--start must be 0 or more seconds, got {args.start:g}")
    if not 0 < args.fps <= MAX_GIF_FPS:
        raise FactsError(f"--fps must be in (0, {MAX_GIF_FPS:g}] (GIF delays are whole centiseconds), got {args.fps:g}")
    if not 16 <= args.size <= 2048:
        raise FactsError(f"--size must be 16..2048 pixels, got {args.size}")
    if args.strip_frames < 1:
        raise FactsError(f"--strip-frames must be at least 1, got {args.strip_frames}")
    # The bytes written follow the option, not the name: refuse a name that would mislabel them.
    if args.output is not None and args.output.suffix.lower() != ".gif":
        raise FactsError(f"{args.output}: -o writes an animated GIF, so name it .gif (--png-strip writes a PNG)")
    if args.png_strip is not None and args.png_strip.suffix.lower() != ".png":
        raise FactsError(f"{args.png_strip}: --png-strip writes a PNG, so name it .png")


def run(args: argparse.Namespace) -> int:
    """Render the preview; return 0."""
    from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
    from facts.toolkit.formats import read_clip
    from facts.render.image_io import hstack, vstack, write_gif, write_png
    from facts.render.takes import render_takes

    _check_args(args)
    mesh = BlendshapeMesh.load(args.mesh or default_mesh_dir())
    paths = [args.source] + ([args.transferred] if args.transferred else [])
    clips = [read_clip(p) for p in paths]
    panels = render_takes(
        mesh,
        clips,
        [p.stem for p in paths],
        fps=args.fps,
        start=args.start,
        seconds=args.seconds,
        size=args.size,
        smooth=not args.flat,
        captions=not args.no_labels,
    )
    for path, clip in zip(paths, clips):
        note = mesh.match(clip.names).note()
        if note:
            print(f"facts preview: note: {path}: {note}", file=sys.stderr)
    n = len(panels)
    gif = args.output or (None if args.png_strip else Path("preview.gif"))
    if gif:
        write_gif(gif, [hstack(list(frame)) for frame in panels], args.fps)
        print(
            f"wrote {gif}: {n} frames ({n / args.fps:.2f} s at {args.fps:g} fps), "
            f"{len(paths)} panel(s) of {args.size}x{args.size}"
        )
    if args.png_strip:
        picked = np.unique(np.linspace(0, n - 1, min(args.strip_frames, n)).round().astype(int))
        write_png(args.png_strip, vstack([hstack(list(panels[picked, k])) for k in range(len(paths))]))
        print(f"wrote {args.png_strip}: {len(picked)} frames x {len(paths)} row(s)")
    return 0
