"""``facts convert``: any clip format to any other, optionally resampled and retargeted."""

from __future__ import annotations

import argparse
from pathlib import Path

from facts.toolkit.lost import DEFAULT_POLICY, POLICIES

NAME = "convert"
HELP = "convert an animation clip between formats, frame rates and rigs"
DESCRIPTION = """\
Read IN in any supported format (livelinkface, csv, a2f, npz; detected from its content)
and write OUT in the format its extension implies: .npz (facts clip), .json (Audio2Face),
.csv (Live Link Face when the clip is a full ARKit-52 set, generic CSV otherwise), .tsv.
--to-format forces the output format, --format the input one.

--to-rig metahuman retargets ARKit shapes to MetaHuman CTRL_expressions_* controls with
Epic's pose weights; --to-rig arkit keeps exactly the 52 ARKit shapes (--fill-missing puts
neutral values in absent ones). --fps resamples to a new rate by linear interpolation,
keeping the duration, at each row's real time when the file's timecodes or time column show
dropped frames or a drifting clock. Live Link Face row timecodes are kept unless the rate
changes.

A bare array (.npy, or a CSV whose first row is numbers) has no names: give its column
order with --names (arkit, livelinkface, alphabetical, mediapipe; 51, 52 or 61 columns) or a
file of names, and its rate with --in-fps. MediaPipe's _neutral column is dropped.

Frames where tracking was lost (Live Link Face rows of only a timecode and 0, CSV rows of
only the time) are filled by --lost: interpolate (default, linear across the gap), hold
(repeat the last tracked frame) or error. Live Link Face and CSV outputs write them back as
lost rows; a .npz records the lost frames and the policy. Converting a take to its own
format without changing it gives the same bytes back.

examples:
  facts convert samples/livelinkface/S07-001.csv take.npz --fps 60
  facts convert take.npz take_mh.csv --to-rig metahuman
  facts convert capture.csv capture.json --in-fps 30
  facts convert take_with_lost_tracking.csv take.npz --lost hold
  facts convert webcam_weights.npy take.csv --names mediapipe --in-fps 30
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", type=Path, metavar="IN", help="clip to read")
    p.add_argument("output", type=Path, metavar="OUT", help="clip to write")
    p.add_argument("--fps", type=float, help="resample to this frame rate (e.g. 60)")
    p.add_argument("--to-rig", help="retarget or select controls: arkit or metahuman")
    p.add_argument("--fill-missing", action="store_true", help="with --to-rig, fill absent controls with neutral")
    p.add_argument("--format", help="input format instead of detecting it (livelinkface, csv, a2f, npz)")
    p.add_argument("--to-format", help="output format instead of the one OUT's extension implies")
    p.add_argument("--in-fps", type=float, help="frame rate of an input that does not give one (CSV without time)")
    p.add_argument("--names", metavar="ORDER|FILE",
                   help="column names of a bare array (.npy, headerless CSV): arkit, livelinkface, alphabetical, "
                        "mediapipe, or a file of names")
    p.add_argument("--lost", choices=POLICIES, default=DEFAULT_POLICY,
                   help="fill frames where tracking was lost: interpolate (default), hold or error")


def run(args: argparse.Namespace) -> int:
    from facts.toolkit.curve_resample import resample_clip
    from facts.toolkit.formats import canonical_format, format_for_writing, read_clip, write_clip
    from facts.toolkit.limits import check_fps
    from facts.toolkit.lost import LOST_KEY, count_spans
    from facts.toolkit.retarget import filled_controls, to_rig

    check_fps(args.fps, "--fps")
    check_fps(args.in_fps, "--in-fps")
    clip = read_clip(args.input, format=args.format, fps=args.in_fps, lost=args.lost, names=args.names)
    filled: tuple[str, ...] = ()
    if args.to_rig:
        filled = filled_controls(clip, args.to_rig) if args.fill_missing else ()
        clip = to_rig(clip, args.to_rig, fill_missing=args.fill_missing)
    if args.fps is not None:
        clip = resample_clip(clip, args.fps)
    fmt = canonical_format(args.to_format) if args.to_format else format_for_writing(clip, args.output)
    out = write_clip(clip, args.output, format=fmt)
    print(f"wrote {out}: {fmt}, {clip.n_frames} frames at {clip.fps:g} fps ({clip.duration:.3f} s), "
          f"{clip.n_controls} controls")
    if filled:
        shown = ", ".join(filled[:6]) + (" ..." if len(filled) > 6 else "")
        print(f"--fill-missing: {len(filled)} of the {clip.n_controls} controls were not in {args.input.name} "
              f"and hold the rig's neutral value ({shown})")
    if LOST_KEY in clip.extras:
        kept = "written as lost rows" if fmt in ("livelinkface", "csv") else f"filled by --lost {args.lost}"
        print(f"tracking lost: {count_spans(clip.extras[LOST_KEY])}, {kept}")
    return 0
