"""``facts export-mesh``: a take as an animated face mesh (GLB morph targets or an OBJ sequence)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "export-mesh"
HELP = "export a take as an animated face mesh: GLB with morph targets, or one OBJ per frame"
DESCRIPTION = """\
Drive a blendshape face mesh with a take and save the animation for a 3D tool.

  glb  one binary glTF 2.0 file: the neutral mesh, one morph target per blendshape and an
       animation of the morph weights (LINEAR, keyed at every frame), which Blender,
       three.js and most viewers play as is
  obj  a folder of OBJs (frame_000000.obj ...), every frame's posed vertices with the same
       triangles, for tools that import mesh sequences

The format follows the output name (.glb, otherwise a folder of OBJs) unless --format says.
Controls match blendshapes by name, ignoring case; others (head rotations) are ignored. The
default mesh is the bundled ARKit face (samples/meshes/arkit-said, Apache-2.0).

examples:
  facts export-mesh samples/livelinkface/S07-001.csv -o s07.glb
  facts export-mesh take.npz --mesh my_face/ -o frames/ --format obj --fps 30
"""

FORMATS = ("glb", "obj")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``facts export-mesh``."""
    p.add_argument("take", type=Path, metavar="TAKE", help="the take to export (any clip format)")
    p.add_argument("--mesh", type=Path, default=None, help="blendshape mesh folder (default: the bundled ARKit face)")
    p.add_argument("-o", "--output", type=Path, required=True, help="a .glb file, or a folder for --format obj")
    p.add_argument("--format", choices=FORMATS, default=None, help="glb or obj (default: from the output name)")
    p.add_argument("--fps", type=float, default=None, help="resample the take to this rate first (default: its own)")
    p.add_argument("--force", action="store_true", help="replace an existing OBJ folder")


def run(args: argparse.Namespace) -> int:
    """Export the animation; return 0."""
    from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
    from facts.render.gltf import write_glb
    from facts.render.obj_sequence import write_obj_sequence
    from facts.toolkit.curve_resample import resample_clip
    from facts.toolkit.errors import FactsError
    from facts.toolkit.formats import read_clip

    fmt = args.format or ("glb" if args.output.suffix.lower() == ".glb" else "obj")
    if fmt == "obj" and args.output.suffix.lower() in (".glb", ".gltf", ".obj"):
        raise FactsError(f"{args.output}: --format obj writes a folder; give a folder name such as frames/")
    if fmt == "glb" and args.output.suffix.lower() != ".glb":
        raise FactsError(f"{args.output}: a GLB file name must end in .glb")
    if args.fps is not None and not args.fps > 0:
        raise FactsError(f"--fps must be a positive frame rate, got {args.fps:g}")
    mesh = BlendshapeMesh.load(args.mesh or default_mesh_dir())
    clip = read_clip(args.take)
    if args.fps is not None:
        clip = resample_clip(clip, args.fps)
    weights = mesh.target_weights(clip.values, clip.names, args.take)
    note = mesh.match(clip.names).note()
    if note:
        print(f"facts export-mesh: note: {args.take}: {note}", file=sys.stderr)
    if fmt == "glb":
        write_glb(
            args.output, mesh.neutral, mesh.faces, mesh.deltas, mesh.names, weights, clip.fps, name=args.take.stem
        )
    else:
        write_obj_sequence(
            args.output, mesh.apply(clip.values, clip.names, args.take), mesh.faces, clip.fps, overwrite=args.force
        )
    print(f"wrote {args.output}: {clip.n_frames} frames at {clip.fps:g} fps, {len(mesh.names)} blendshapes ({fmt})")
    return 0
