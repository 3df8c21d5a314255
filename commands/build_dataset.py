"""``facts build-dataset``: a windowed, normalised, versioned dataset from a manifest."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "build-dataset"
HELP = "build a training dataset (windows, styles, viseme targets) from a manifest of takes"
DESCRIPTION = """\
Read every take a manifest lists, resample it to one frame rate, keep the rig's controls,
attach its per-frame viseme targets (the manifest's `aligned` column, written by
`facts align`), and store everything as memory-mappable arrays with a window index, style
labels and normalisation statistics from the training split only.

Splits are by take (windows of one take never land in two splits), stratified over the style
labels and reproducible for a --seed; a manifest `split` column overrides, and
--holdout-sentences keeps whole sentences out of training. Takes shorter than --window are
reported and left out. Frames where tracking was lost (Live Link Face rows of only a
timecode and 0) never reach a window: each take is stored as its tracked stretches, and the
frames left out are reported and recorded in meta.json (--lost error refuses such takes
instead). Takes whose timecodes show dropped frames are resampled at their rows' real times. The
directory appears only when complete (an interrupted build leaves nothing that looks valid);
--force replaces an existing dataset (never another folder).

examples:
  facts build-dataset corpus/manifest.csv -o data/corpus-60
  facts build-dataset manifest.csv -o data/emo --styles emotion --val 0.1 --test 0.1 \\
      --labels emotion=happy,neutral,sad --holdout-sentences 1
  facts dataset-info data/corpus-60
"""


def _labels(text: str) -> tuple[str, tuple[str, ...]]:
    axis, sep, values = text.partition("=")
    labels = tuple(v.strip() for v in values.split(",") if v.strip())
    if not sep or not axis.strip() or not labels:
        raise argparse.ArgumentTypeError(f"expected AXIS=label,label,... got {text!r}")
    return axis.strip(), labels


def _styles(text: str) -> tuple[str, ...]:
    axes = tuple(a.strip() for a in text.split(",") if a.strip())
    if not axes:
        raise argparse.ArgumentTypeError("expected a comma-separated list of style columns")
    return axes


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("manifest", type=Path, help="manifest (.csv or .jsonl) listing the takes")
    p.add_argument("-o", "--out", type=Path, required=True, help="dataset directory to write")
    p.add_argument("--fps", type=float, default=60.0, help="dataset frame rate (default: 60)")
    p.add_argument("--window", type=int, default=30, help="window length T in frames (default: 30)")
    p.add_argument("--stride", type=int, default=1, help="frames between window starts (default: 1)")
    p.add_argument(
        "--rig",
        choices=("auto", "arkit", "metahuman"),
        default="auto",
        help="rig profile whose controls to keep (default: auto-detect)",
    )
    p.add_argument(
        "--styles", type=_styles, default=None, help="style columns to use, e.g. emotion,actor (default: all)"
    )
    p.add_argument(
        "--labels",
        type=_labels,
        action="append",
        default=[],
        metavar="AXIS=A,B,C",
        help="the full label vocabulary of an axis; other values are errors (repeatable)",
    )
    p.add_argument("--val", type=float, default=0.1, help="fraction of takes for validation (default: 0.1)")
    p.add_argument("--test", type=float, default=0.0, help="fraction of takes for test (default: 0)")
    p.add_argument("--seed", type=int, default=0, help="seed for the split (default: 0)")
    p.add_argument(
        "--holdout-sentences",
        type=float,
        default=None,
        metavar="N|FRACTION",
        help="split by sentence instead: N sentences (or a fraction) go wholly to val/test",
    )
    p.add_argument(
        "--fill-missing",
        action="store_true",
        help="fill controls a take lacks with the rig's neutral value instead of failing",
    )
    p.add_argument(
        "--jobs", type=int, default=1, help="worker processes reading takes (default: 1; the result is the same)"
    )
    p.add_argument("--lost", choices=("leave-out", "error"), default="leave-out",
                   help="frames where tracking was lost: leave them out of every window (default) or refuse")
    p.add_argument("--force", action="store_true",
                   help="replace an existing dataset directory (only one that is a facts dataset)")


def run(args: argparse.Namespace) -> int:
    from facts.datasets.build import BuildOptions, build_dataset
    from facts.toolkit.errors import FactsError

    labels = dict(args.labels)
    if len(labels) != len(args.labels):
        raise FactsError("--labels names the same axis twice")
    options = BuildOptions(
        fps=args.fps,
        window=args.window,
        stride=args.stride,
        rig=args.rig,
        styles=args.styles,
        labels=labels,
        val=args.val,
        test=args.test,
        seed=args.seed,
        holdout_sentences=args.holdout_sentences,
        fill_missing=args.fill_missing,
        lost=args.lost,
    )
    report = build_dataset(
        args.manifest,
        args.out,
        options,
        force=args.force,
        jobs=args.jobs,
        on_warning=lambda w: print(f"facts build-dataset: warning: {w}", file=sys.stderr),
    )
    print("\n".join(report.summary_lines()))
    return 0
