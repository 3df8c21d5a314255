"""``facts manifest``: a versioned manifest from a folder of takes, labels taken from their paths."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "manifest"
HELP = "write a manifest for a folder of your own takes (style labels from the path)"
DESCRIPTION = """\
Walk DIR for animation files (.csv, .tsv, .txt, .json, .npz, .npy) and write a manifest that
`facts align --manifest` and `facts build-dataset` read. --pattern says how a take's path
below DIR spells its labels: each {name} matches one folder or file-name piece, {take} is
the take's own name, {_} matches anything and is ignored, and {sentence}, {split},
{pair_group}, {transcript} fill those manifest columns; every other {name} becomes a style
axis. A WAV and a TextGrid in the take's folder are paired with it when named like it, or
like the end of its name after a _ or - (bs_value_1114_2_01.npy and 1114_2_01.wav, as
FACEGOOD names them), and the take then gets an `aligned` path for `facts align` to write. A
file that matches no pattern is an error, so no take is left out silently. The labels found
per axis are printed.

Bare arrays (.npy of weights, as FACEGOOD ships them) need their column names and rate: the
names .npy (an array of strings) beside them, or in a folder above, is found and used (it is
not a take), or --names gives an order or a file; --fps gives the rate. Both are written in
the manifest's `names` and `fps` columns, which build-dataset and align read.

Every take is read once to hash its values: two takes with the same values (one take filed
under two labels) are reported, naming both, and copies in two different {split} folders
are refused.

examples:
  facts manifest captures -o captures/manifest.csv --pattern "{actor}/{emotion}/{take}.csv"
  facts manifest takes -o manifest.csv --pattern "{emotion}_{take}.csv"
  facts align --manifest captures/manifest.csv --model models/phonemes.onnx
  facts build-dataset captures/manifest.csv -o data/mine --styles emotion
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("folder", type=Path, metavar="DIR", help="folder holding the takes")
    p.add_argument("-o", "--out", type=Path, required=True, help="manifest to write (.csv or .jsonl)")
    p.add_argument("--pattern", required=True,
                   help='path of a take below DIR with {fields}, e.g. "{actor}/{emotion}/{take}.csv"')
    p.add_argument("--names", metavar="ORDER|FILE", default=None,
                   help="column names of bare .npy arrays (default: the names .npy found beside them)")
    p.add_argument("--fps", type=float, default=None, help="frame rate of bare .npy arrays")
    p.add_argument("--force", action="store_true", help="replace an existing manifest")


def run(args: argparse.Namespace) -> int:
    import sys

    from facts.toolkit.errors import FactsError
    from facts.toolkit.limits import check_fps
    from facts.toolkit.manifest_scan import scan_folder, write_folder_manifest

    if args.out.exists() and not args.force:
        raise FactsError(f"{args.out}: already exists; pass --force to replace it")
    check_fps(args.fps, "--fps")
    scan = scan_folder(args.folder, args.pattern, args.out, names=args.names, fps=args.fps,
                       on_warning=lambda w: print(f"facts manifest: warning: {w}", file=sys.stderr))
    out = write_folder_manifest(scan, args.out)
    print(f"wrote {out}")
    print("\n".join(scan.summary_lines()))
    if not scan.axes:
        print("no style axis in the pattern: name one, e.g. {emotion}, to train style transfer")
    return 0
