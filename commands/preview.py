"""``facts preview``: render takes on a blendshape face, side by side, as a video with sound, a GIF or a PNG strip.

The rendering itself is :func:`facts.render.takes.render_takes` (videos through
:func:`facts.render.face_video.write_face_video`); this module reads the takes, the audio and
the aligned visemes, checks the options and writes the files.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

NAME = "preview"
HELP = "render takes side by side on a face mesh: MP4/WebM video with sound, GIF, or PNG strip"
DESCRIPTION = """\
Pose a blendshape face mesh with each frame of one or more takes and render them side by
side (software rasteriser, no display or GPU needed), on the same camera and frames, so lip
closures and openings can be compared: for example SOURCE, TRANSFERRED and the TRUE target
take. Controls match the mesh's blendshapes by name, ignoring case (Live Link Face's JawOpen
drives jawOpen); controls without a blendshape (head rotations) are ignored.

The default mesh is the bundled ARKit face (samples/meshes/arkit-said, Apache-2.0); --mesh
takes any folder with Neutral.obj plus one OBJ per blendshape in the same vertex order.

Outputs, by the name given to -o:
  .mp4   H.264 video with the take's --audio as AAC, in sync, at the animation's frame
         rate (the first take's, or --fps); each panel under its caption (--label, default
         the file name), and under the faces the time code (HH:MM:SS:FF and frame number)
         and, with --aligned, the viseme being spoken. Default span: the whole take.
  .webm  the same as VP9 + Opus (what every browser build plays)
  .gif   a silent animated GIF at --fps (default 30, at most 50), the default span 4 s
  --png-strip FILE.png: --strip-frames frames evenly spaced over the span, one row per take
With neither -o nor --png-strip, preview.gif is written. Video needs the optional package
PyAV: pip install 'facts[video]'.

examples:
  facts preview take.csv transferred.csv truth.csv -o compare.mp4 --audio take.wav \\
      --aligned take.aligned.npz --label "source neutral" --label "happy" --label "true happy"
  facts preview samples/livelinkface/S07-001.csv -o s07.gif --start 2 --seconds 3
  facts preview take.csv transferred.npz -o compare.gif --size 320 --png-strip compare.png
"""

#: Default span of a GIF or PNG strip (a video shows the whole take unless --seconds says otherwise).
GIF_SECONDS = 4.0
GIF_FPS = 30.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``facts preview``."""
    p.add_argument("takes", type=Path, nargs="+", metavar="TAKE", help="takes to show side by side (any clip format)")
    p.add_argument("--mesh", type=Path, default=None, help="blendshape mesh folder (default: the bundled ARKit face)")
    p.add_argument(
        "-o", "--output", type=Path, default=None,
        help="video (.mp4, .webm) or animated GIF (.gif) to write (default preview.gif unless --png-strip)",
    )
    p.add_argument("--audio", type=Path, default=None, help="the take's audio (WAV, FLAC, OGG), for a video")
    p.add_argument("--audio-offset", type=float, default=0.0,
                   help="when the audio starts on the animation's clock, in seconds (default 0; positive: later)")
    p.add_argument("--aligned", type=Path, default=None,
                   help="aligned file of the first take (facts align): shows the current viseme in a video")
    p.add_argument("--label", action="append", default=None, metavar="TEXT",
                   help="caption of a panel, once per take in order (default: the file names)")
    p.add_argument("--png-strip", type=Path, default=None, help="also (or only) write a PNG strip of sampled frames")
    p.add_argument("--strip-frames", type=int, default=8, help="frames in the PNG strip (default 8)")
    p.add_argument("--start", type=float, default=0.0, help="first second to show (default 0)")
    p.add_argument("--seconds", type=float, default=None,
                   help=f"how many seconds to show (default: a video the whole take, a GIF {GIF_SECONDS:g})")
    p.add_argument("--fps", type=float, default=None,
                   help=f"frames per second (default: a video the take's rate, a GIF {GIF_FPS:g}, at most 50)")
    p.add_argument("--size", type=int, default=256, help="panel width and height in pixels (default 256)")
    p.add_argument("--flat", action="store_true", help="flat shading per triangle instead of smooth")
    p.add_argument("--no-labels", action="store_true", help="leave out the take names and frame times of a GIF")


def _is_video(path: Path | None) -> bool:
    from facts.render.video import CONTAINERS

    return path is not None and path.suffix.lower() in CONTAINERS


def _check_args(args: argparse.Namespace) -> None:
    from facts.render.image_io import MAX_GIF_FPS
    from facts.render.video import CONTAINERS, MAX_VIDEO_FPS
    from facts.toolkit.errors import FactsError

    video = _is_video(args.output)
    if args.seconds is not None and not args.seconds > 0:
        raise FactsError(f"--seconds must be a positive number of seconds, got {args.seconds:g}")
    if not args.start >= 0:
        raise FactsError(f"--start must be 0 or more seconds, got {args.start:g}")
    top = MAX_VIDEO_FPS if video else MAX_GIF_FPS
    if args.fps is not None and not 0 < args.fps <= top:
        why = "" if video else " (GIF delays are whole centiseconds)"
        raise FactsError(f"--fps must be in (0, {top:g}]{why}, got {args.fps:g}")
    if not 16 <= args.size <= 2048:
        raise FactsError(f"--size must be 16..2048 pixels, got {args.size}")
    if args.strip_frames < 1:
        raise FactsError(f"--strip-frames must be at least 1, got {args.strip_frames}")
    # The bytes written follow the name: refuse a name that would mislabel them.
    if args.output is not None and not video and args.output.suffix.lower() != ".gif":
        kinds = ", ".join([*CONTAINERS, ".gif"])
        raise FactsError(f"{args.output}: -o writes a video or an animated GIF, so name it {kinds}")
    if args.png_strip is not None and args.png_strip.suffix.lower() != ".png":
        raise FactsError(f"{args.png_strip}: --png-strip writes a PNG, so name it .png")
    if not video and (args.audio or args.aligned):
        given = "--audio" if args.audio else "--aligned"
        raise FactsError(f"{given} goes into a video: name -o FILE.mp4 (or .webm); a GIF has no sound")
    if args.label is not None and len(args.label) != len(args.takes):
        raise FactsError(f"--label was given {len(args.label)} time(s) for {len(args.takes)} take(s): once per take")


def _audio(args: argparse.Namespace) -> tuple[np.ndarray, int, float] | None:
    from facts.toolkit.wav import read_audio

    if args.audio is None:
        return None
    sound = read_audio(args.audio, mono=True)
    return sound.samples, sound.rate, args.audio_offset


def _visemes(args: argparse.Namespace, first_take):
    from facts.phonemes.aligned import read_aligned
    from facts.render.face_video import VisemeTrack
    from facts.toolkit.errors import FactsError

    if args.aligned is None:
        return None
    aligned = read_aligned(args.aligned)
    if abs(aligned.fps - first_take.fps) > 1e-3:
        raise FactsError(f"{args.aligned}: aligned at {aligned.fps:g} fps but {args.takes[0]} is at "
                         f"{first_take.fps:g} fps (align the take at its own rate)")
    return VisemeTrack(aligned.viseme_probs.argmax(-1), aligned.fps)


def _write_video(args: argparse.Namespace, mesh, clips: list, labels: list[str]) -> None:
    from facts.render.face_video import write_face_video
    from facts.render.video import require_av

    require_av()
    fps = args.fps or clips[0].fps
    path, n = write_face_video(
        args.output, mesh, clips, labels, fps=fps, start=args.start, seconds=args.seconds, size=args.size,
        smooth=not args.flat, audio=_audio(args), visemes=_visemes(args, clips[0]),
    )
    sound = f", sound from {args.audio}" if args.audio else ", no sound"
    print(f"wrote {path}: {n} frames ({n / fps:.2f} s at {fps:g} fps), {len(clips)} panel(s) of "
          f"{args.size}x{args.size}{sound}")


def _write_pictures(args: argparse.Namespace, mesh, clips: list, labels: list[str]) -> None:
    from facts.render.image_io import hstack, vstack, write_gif, write_png
    from facts.render.takes import render_takes

    fps = args.fps or GIF_FPS
    panels = render_takes(
        mesh, clips, labels, fps=fps, start=args.start, seconds=args.seconds or GIF_SECONDS, size=args.size,
        smooth=not args.flat, captions=not args.no_labels,
    )
    n = len(panels)
    gif = None if _is_video(args.output) else args.output or (None if args.png_strip else Path("preview.gif"))
    if gif:
        write_gif(gif, [hstack(list(frame)) for frame in panels], fps)
        print(f"wrote {gif}: {n} frames ({n / fps:.2f} s at {fps:g} fps), "
              f"{len(clips)} panel(s) of {args.size}x{args.size}")
    if args.png_strip:
        picked = np.unique(np.linspace(0, n - 1, min(args.strip_frames, n)).round().astype(int))
        write_png(args.png_strip, vstack([hstack(list(panels[picked, k])) for k in range(len(clips))]))
        print(f"wrote {args.png_strip}: {len(picked)} frames x {len(clips)} row(s)")


def run(args: argparse.Namespace) -> int:
    """Render the preview; return 0."""
    from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
    from facts.toolkit.formats import read_clip

    _check_args(args)
    mesh = BlendshapeMesh.load(args.mesh or default_mesh_dir())
    clips = [read_clip(p) for p in args.takes]
    labels = args.label or [p.stem for p in args.takes]
    if _is_video(args.output):
        _write_video(args, mesh, clips, labels)
    if not _is_video(args.output) or args.png_strip:
        _write_pictures(args, mesh, clips, labels)
    for path, clip in zip(args.takes, clips):
        note = mesh.match(clip.names).note()
        if note:
            print(f"facts preview: note: {path}: {note}", file=sys.stderr)
    return 0
