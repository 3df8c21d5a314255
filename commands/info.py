"""``facts info``: what a file holds (format, frames, rate, rig, value ranges) and its problems.

Each file goes to the entries of :data:`DESCRIBERS` in order: the first that claims it and
returns lines describes it (one may decline with ``None`` after a closer look). The last
entry, the animation-clip describer, takes anything and reports a clear error for what it
cannot read. Another kind of file is one more :class:`Describer` placed before it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from facts.toolkit.clip import Clip
    from facts.toolkit.rigs import RigMatch

NAME = "info"
HELP = "describe clips, aligned takes, TextGrids, warps, checkpoints and ONNX exports"
DESCRIPTION = """\
Describe each FILE: for an animation clip (Live Link Face CSV, generic CSV, Audio2Face JSON,
facts .npz) its format, frames, frame rate, duration and start timecode; which rig profile
its control names match (arkit, metahuman, or a custom rig of its own names) with missing
and unknown names; each control's min and max; and problems worth knowing before training:
constant columns, values outside the rig's usual range (0..1 for ARKit and MetaHuman),
frames where tracking was lost (count and frame spans), and from Live Link Face timecodes the
nominal rate (timecode base and step) beside the measured one, dropped and repeated frames
and timecode jumps with their frame numbers, and what the time model facts transfer and facts
live share does with the take on a --model-fps model (default 60): in-between frames for
dropped frames or a clock that runs slow, stale rows, segments, or resampling for a take more
than 1% faster than the model. For an aligned take (facts .npz of phoneme/viseme
probabilities) its frames, rate, phone source and viseme histogram. For a training
checkpoint (.safetensors) its kind, step, rig, style axes, networks and metrics. For an ONNX
export its model card (what, version, controls, style code layout, inputs and outputs,
checkpoint, parity). Praat TextGrids and `facts synth` time warps are summarised too.

A generic CSV without a time column needs its rate: --fps. A bare array (.npy, or a CSV
whose first row is numbers) needs --names too: info says which known column orders (arkit,
livelinkface, alphabetical, mediapipe) its column count fits, and never guesses.

examples:
  facts info samples/livelinkface/S07-001.csv
  facts info take.csv --fps 30 --brief
  facts info weights.npy --names mediapipe --fps 30
  facts info corpus/aligned/*.npz runs/g/best.safetensors exports/stargan.v1.onnx
"""


@dataclass(frozen=True)
class Describer:
    """One kind of file ``facts info`` understands: ``claims(path)`` says cheaply whether the
    file may be of this kind; ``describe(path, args)`` returns the report's lines, or ``None``
    when the file turns out not to be (the next describer is tried)."""

    kind: str
    claims: Callable[[Path], bool]
    describe: Callable[[Path, argparse.Namespace], list[str] | None]


def _is_aligned(path: Path) -> bool:
    from facts.phonemes.aligned import is_aligned_file

    return path.is_file() and is_aligned_file(path)


def _describe_aligned(path: Path, args: argparse.Namespace) -> list[str]:
    from facts.phonemes.aligned import describe, read_aligned

    return describe(read_aligned(path))


def _describe_checkpoint(path: Path, args: argparse.Namespace) -> list[str] | None:
    from facts.train.checkpoint import (
        describe,  # imports torch: only for .safetensors files
    )

    return describe(path)


def _timing_lines(clip: Clip) -> tuple[str, list[str]]:
    """(a timing line, problem lines) from the file's timecodes; empty without timecodes."""
    from facts.toolkit.format_livelinkface import TIMING_KEY

    timing = clip.extras.get(TIMING_KEY)
    if timing is None:
        return "", []
    return f"  timing: {timing.summary()}", timing.problems()


def _lost_problems(clip: Clip) -> list[str]:
    from facts.toolkit.lost import LOST_KEY, POLICY_KEY, describe_spans, lost_mask

    if LOST_KEY not in clip.extras:
        return []
    mask = lost_mask(clip.extras, clip.n_frames)
    return [f"tracking lost: {describe_spans(mask, clip.fps)}; commands fill them by --lost "
            f"(here: {clip.extras.get(POLICY_KEY)}), build-dataset leaves them out"]


def _range_problems(clip: Clip, match: RigMatch) -> list[str]:
    rng = match.profile.value_range
    if rng is None:
        return []
    lo, hi = rng
    out = []
    for canon, src in match.mapping.items():
        col = clip.column(src)
        cmin, cmax = float(col.min()), float(col.max())
        if cmin < lo - 1e-6 or cmax > hi + 1e-6:
            out.append(f"{src} [{cmin:.4g}, {cmax:.4g}]")
    if not out:
        return []
    shown = ", ".join(out[:8]) + (f" ... ({len(out)} in all)" if len(out) > 8 else "")
    return [f"values outside {lo:g}..{hi:g} for {match.profile.name}: {shown}"]


def _names(names: tuple[str, ...], limit: int = 12) -> str:
    if not names:
        return "none"
    return ", ".join(names[:limit]) + (f" ... ({len(names)} in all)" if len(names) > limit else "")


def describe_clip(clip: Clip, format_name: str, brief: bool = False, model_fps: float = 60.0) -> list[str]:
    """The report's lines for an animation clip read as ``format_name`` (its time model on a
    ``model_fps`` model)."""
    from facts.toolkit.formats import FORMATS
    from facts.toolkit.frame_grid import grid_effect
    from facts.toolkit.lost import lost_mask
    from facts.toolkit.rigs import detect_rig

    match = detect_rig(clip.names)
    timing_note, timing_problems = _timing_lines(clip)
    lines = [
        f"format: {format_name} ({FORMATS[format_name].description})",
        f"frames: {clip.n_frames}  fps: {clip.fps:g}  duration: {clip.duration:.3f} s"
        + (f"  start timecode: {clip.start_timecode}" if clip.start_timecode else ""),
        *([timing_note] if timing_note else []),
        *([f"  time model: {effect}"] if (effect := grid_effect(clip, model_fps)) else []),
        f"controls: {clip.n_controls}  rig: {match.profile.name} ({len(match.mapping)}/{len(match.profile.controls)} "
        f"matched)",
    ]
    if match.profile.name != "custom":
        lines.append(f"  missing: {_names(match.missing)}")
        lines.append(f"  unknown: {_names(match.unknown)}")
        if match.extra:
            lines.append(f"  extra known columns: {_names(match.extra)}")
    mouth = [c for c in match.profile.groups.get("mouth", ()) if c in match.mapping]
    lines.append(f"  mouth group (lips + jaw + tongue): {len(mouth)} controls")
    tracked = clip.values[~lost_mask(clip.extras, clip.n_frames)]  # filled lost frames are not data
    mins, maxs = tracked.min(axis=0), tracked.max(axis=0)
    constant = tuple(n for n, a, b in zip(clip.names, mins, maxs) if a == b)
    problems = []
    if constant:
        problems.append(f"constant columns ({len(constant)}): {_names(constant, 8)}")
    problems += _range_problems(clip, match)
    problems += _lost_problems(clip)
    problems += timing_problems
    if match.missing and match.profile.name != "custom":
        problems.append(f"{len(match.missing)} {match.profile.name} controls missing")
    lines.append("problems:" + ("" if problems else " none"))
    lines += [f"  - {p}" for p in problems]
    if not brief:
        width = max((len(n) for n in clip.names), default=7)
        lines.append(f"  {'control':<{width}}  {'min':>10} {'max':>10}")
        for n, a, b in zip(clip.names, mins.tolist(), maxs.tolist()):
            lines.append(f"  {n:<{width}}  {a:10.4f} {b:10.4f}" + ("  constant" if a == b else ""))
    return lines


def _describe_any_clip(path: Path, args: argparse.Namespace) -> list[str]:
    from facts.toolkit.formats import canonical_format, detect_format, read_clip

    fmt = canonical_format(args.format) if args.format else detect_format(path)
    clip = read_clip(path, format=fmt, fps=args.fps, names=args.names)
    return describe_clip(clip, fmt, brief=args.brief, model_fps=args.model_fps)


def _is_npy(path: Path) -> bool:
    from facts.toolkit.format_array import is_npy

    return path.is_file() and is_npy(path)


def _describe_names_npy(path: Path, args: argparse.Namespace) -> list[str] | None:
    """A ``.npy`` of strings: a names file for ``--names`` (declines a ``.npy`` of numbers)."""
    from facts.toolkit.name_orders import names_in_npy
    from facts.toolkit.rigs import detect_rig
    from facts.toolkit.versioned_npz import load_npy

    names = names_in_npy(path)
    if names is None:
        return None
    match = detect_rig(names)
    return [
        f"format: names file (.npy of {len(names)} strings, shape {load_npy(path).shape}): the column names of a "
        f"bare array, for --names {path.name}",
        f"names: {_names(names, 8)}",
        f"rig: {match.profile.name} ({len(match.mapping)}/{len(match.profile.controls)} matched)",
    ]


def _is_statistics(path: Path) -> bool:
    from facts.toolkit.input_files import read_head

    return path.suffix.lower() == ".json" and b'"facts.style-statistics"' in read_head(path, 256)


def _describe_statistics(path: Path, args: argparse.Namespace) -> list[str]:
    """A statistics file of ``facts fit-statistics``: its styles, controls and closure model."""
    from facts.statistics.fit import read_statistics

    stats = read_statistics(path)
    lines = [f"format: facts statistics (facts.style-statistics v1) from {stats.source}",
             f"rig: {stats.rig}  controls: {len(stats.controls)}  fps: {stats.fps:g}  spectra: {stats.nfft} frames",
             "styles:"]
    for key, m in sorted(stats.styles.items()):
        shown = ", ".join(f"{a}={labels[v]}" for (a, labels), v in zip(stats.axes, key))
        lines.append(f"  {shown}: {m.frames} frames ({m.frames / stats.fps:.1f} s)")
    lines.append(f"closures: kept, lip gap of {stats.lip_gap.source}" if stats.lip_gap is not None
                 else "closures: not kept (no face mesh drives these controls)")
    lines.append("use: facts transfer TAKE --method offset|moments|spectral --statistics " + path.name
                 + " --from AXIS=LABEL --style AXIS=LABEL -o OUT")
    return lines


def _describe_textgrid(path: Path, args: argparse.Namespace) -> list[str]:
    from facts.phonemes.textgrid import describe, read_textgrid

    return ["format: Praat TextGrid"] + describe(read_textgrid(path))


def _is_warp(path: Path) -> bool:
    from facts.toolkit.versioned_npz import schema_of

    return path.suffix.lower() == ".npz" and schema_of(path) == "facts.warp"


def _describe_warp(path: Path, args: argparse.Namespace) -> list[str]:
    from facts.synth.timewarp import read_warp

    w = read_warp(path)
    return [
        "format: facts time warp (schema facts.warp), from `facts synth`",
        f"frames: {w.n_frames}  fps: {w.fps:g}  duration: {w.duration:.3f} s  "
        f"canonical duration: {w.canonical_duration:.3f} s",
        f"pair group: {w.pair_group}  knots: {len(w.knots_take)}",
    ]


def _describe_onnx(path: Path, args: argparse.Namespace) -> list[str]:
    from facts.export.model_card import card_from_onnx

    card = card_from_onnx(path)
    axes = "; ".join(f"{a['name']} [{a['offset']}:{a['offset'] + a['size']}]: {', '.join(a['labels'])}"
                     for a in card["style_axes"])
    parity = card.get("parity") or {}
    return [
        f"format: facts ONNX export v{card['export_version']} ({card['what']}"
        f"{', streaming' if card.get('streaming') else ''}, opset {card.get('opset')})",
        f"rig: {card['rig']}  controls: {len(card['controls'])}  fps: {card['fps']:g}",
        f"style code ({card['style_code_length']}): {axes}",
        "inputs: " + ", ".join(i["name"] for i in card["inputs"])
        + "  outputs: " + ", ".join(o["name"] for o in card["outputs"]),
        f"checkpoint: {card['checkpoint']['path']} (step {card['checkpoint']['step']}, "
        f"sha256 {card['checkpoint']['sha256'][:16]})",
        f"parity vs PyTorch: max |error| {parity.get('max_abs_error', float('nan')):.2e}",
        *([_closures_line(card), _jitter_line(card)] if card["what"] == "generator" else []),
    ]


def _jitter_line(card: dict) -> str:
    """Whether a generator export gives back the input's jitter, and over what, from its card's ``jitter``."""
    from facts.export.model_card import jitter_scope

    if "jitter" not in card:
        return f"jitter: not said (a model card of version {card['version']}; export it again to say)"
    if card["jitter"] is None:
        return "jitter: as the model transfers it (not kept)"
    over = "the take's" if jitter_scope(card) == "take" else "each control's"
    return f"jitter: {over} kept at the input's ({card['jitter']['band_frames']}-frame band)"


def _closures_line(card: dict) -> str:
    """How a generator export keeps closed lips closed itself, from its card's ``closures``."""
    if "closures" not in card:
        return f"closed lips: not said (a model card of version {card['version']}; export it again to say)"
    c = card["closures"]
    if c is None:
        return "closed lips: not kept by the model itself"
    names = c["controls"]
    which = ("every lip control" if len(names) == len(card["controls"]) else
             f"{len(names)} controls ({', '.join(names[:6])}{' ...' if len(names) > 6 else ''})")
    how = (f"one share per take, at least {c['take_quantile']:g} of the closed frames" if c["take_quantile"] > 0
           else "a share per frame")
    return f"closed lips: kept by the model, {how}, blending back {which}"


#: Tried in order; the first whose ``claims`` is true describes the file.
DESCRIBERS: list[Describer] = [
    Describer("aligned take", _is_aligned, _describe_aligned),
    Describer("statistics file", _is_statistics, _describe_statistics),
    Describer("training checkpoint", lambda path: path.suffix.lower() == ".safetensors", _describe_checkpoint),
    Describer("TextGrid", lambda path: path.suffix.lower() == ".textgrid", _describe_textgrid),
    Describer("time warp", _is_warp, _describe_warp),
    Describer("ONNX export", lambda path: path.suffix.lower() == ".onnx", _describe_onnx),
    Describer("names file", _is_npy, _describe_names_npy),
    Describer("animation clip", lambda path: True, _describe_any_clip),
]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", type=Path, metavar="FILE", help="files to describe")
    p.add_argument("--format", help="read clips as this format (livelinkface, csv, a2f, npz) instead of detecting it")
    p.add_argument("--fps", type=float, help="frame rate of a clip whose file does not give one (overrides the file)")
    p.add_argument("--brief", action="store_true", help="leave out the per-control min/max table")
    p.add_argument("--model-fps", type=float, default=60.0,
                   help="the rate of the model the time model line assumes (default 60, the dataset default)")
    p.add_argument("--names", metavar="ORDER|FILE",
                   help="column names of a bare array (.npy, headerless CSV): arkit, livelinkface, alphabetical, "
                        "mediapipe, or a file of names")


def describe_file(path: Path, args: argparse.Namespace) -> list[str]:
    """The report's lines for one file, from the first describer that claims it."""
    describers = DESCRIBERS[-1:] if args.format else DESCRIBERS
    for d in describers[:-1]:
        if d.claims(path):
            lines = d.describe(path, args)
            if lines is not None:
                return lines
    return describers[-1].describe(path, args)  # claims everything and never declines


def run(args: argparse.Namespace) -> int:
    from facts.toolkit.errors import FactsError
    from facts.toolkit.limits import check_fps

    check_fps(args.model_fps, "--model-fps")
    status = 0
    for i, path in enumerate(args.files):
        try:
            lines = describe_file(path, args)
        except FactsError as e:
            if len(args.files) == 1:
                raise
            print(f"facts info: error: {e}", file=sys.stderr)
            status = 1
            continue
        print(("\n" if i else "") + f"{path}:")
        print("\n".join(f"  {line}" for line in lines))
    return status
