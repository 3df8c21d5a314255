"""``facts transfer``: apply a trained generator to takes, writing the same format back."""

from __future__ import annotations

import argparse
from pathlib import Path

from facts.statistics.methods import METHODS
from facts.toolkit.frame_grid import DEFAULT_RESET_AFTER
from facts.toolkit.lost import DEFAULT_POLICY, POLICIES

NAME = "transfer"
HELP = "transfer takes to another style (emotion, actor) keeping lip-sync"
DESCRIPTION = """\
Transfer a take (any readable format) to a target style and write it in the same format,
with the same frame times. Only the model's controls change: other columns (head and eye
rotations, timecodes, controls the model does not know) pass through untouched, byte for
byte in Live Link Face and CSV files (header spelling, formatting, line endings too).

Time: each row goes on the model frame nearest its time (Live Link Face timecodes, a time
column, or the take's rate), frames in between linear, each row's output read on its own
frame, and a gap of more than --reset-after seconds starts from a fresh state: the rule
facts live follows, so a take from a drifting or 30 Hz phone gives what the relay gives.
Only a take more than 1% faster than the model is resampled.

Frames where tracking was lost (Live Link Face rows of only a timecode and 0) are filled for
the network by --lost (interpolate, the default; hold; or error) and written back as the lost
rows they were.

--style names the target labels (axis=label, comma separated). Axes not named keep the
source label from --from. --strength 0..1 blends source and target codes (0 = the source
style, 1 = the full target; below 1 needs --from for every axis). A manifest's style columns
give each take's --from automatically.

The model is an exported .onnx or a checkpoint (.safetensors); onnxruntime runs it by
default, PyTorch with --backend torch (checkpoints only).

No model: --method offset|moments|spectral with --statistics (from facts fit-statistics)
moves the take by the training styles' statistics alone (the mean offset; per-control moment
matching; spectral matching: the motion reshaped to the target style's power spectrum, then
moment matching), keeping closed lips closed: by default a share per frame over every lip
control, every closed frame kept; --closures take keeps them as the real-takes recipe's model
does, one share for the whole take on the speech controls (jaw, tongue, the lips' opening), so
the mouth keeps more of its motion and the smile, frown and press keep the style's values, for
a few closed frames (at least 90% stay closed). These need the take's own style (--from, or a
manifest's style columns). --reference TAKE (the same performer in --reference-style, by
default emotion=neutral when the statistics have that label) moves the take relative to that
performer's own face, for a performer the training takes never saw. It works with --model too
(give the statistics of the model's dataset): the model reads the take moved by how far the
reference sits from the training performers' face in that style; a model on the statistics
(net.base) then gives moment matching with the reference plus what it adds to moment matching,
any other its output moved back; clipped to the rig's range, closed lips kept closed.

examples:
  facts transfer take.csv --model exports/stargan.v1.onnx --style emotion=happy -o happy.csv
  facts transfer take.csv --model runs/stargan/best.safetensors --backend torch \\
      --style emotion=sad --from emotion=neutral,actor=A --strength 0.5 -o sad-half.csv
  facts transfer corpus/manifest.csv --model exports/stargan.v1.onnx --style emotion=happy -o out/happy/
  facts transfer take.csv --method spectral --statistics ds/statistics.json --from emotion=sad \\
      --style emotion=happy -o happy.csv
  facts transfer take.csv --method spectral --closures take --statistics ds/statistics.json \\
      --from emotion=sad --style emotion=happy -o happy.csv
  facts transfer new_actor/sad.csv --model exports/real.v1.onnx --from emotion=sad --style emotion=happy \\
      --reference new_actor/neutral.csv --statistics ds/statistics.json -o happy.csv
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", type=Path,
                   help="a take, a folder of takes, or a manifest (.csv/.jsonl with take,animation)")
    how = p.add_mutually_exclusive_group(required=True)
    how.add_argument("--model", type=Path, help="exported .onnx or checkpoint .safetensors")
    how.add_argument("--method", choices=METHODS, help="no model: a statistical transfer (needs --statistics)")
    p.add_argument("--closures", choices=("frame", "take"), default="frame",
                   help="with --method: keep closed lips closed by a share per frame over every lip control "
                        "(frame, the default) or one share per take on the speech controls (take)")
    p.add_argument("--statistics", type=Path, default=None,
                   help="statistics file for --method, or with --model for --reference (facts fit-statistics)")
    p.add_argument("--reference", type=Path, default=None,
                   help="a take of the same performer in --reference-style (with --model, needs --statistics)")
    p.add_argument("--reference-style", default=None,
                   help="the reference take's style (default emotion=neutral when the statistics know it)")
    p.add_argument("--style", required=True, help="target style, e.g. emotion=happy[,actor=B]")
    p.add_argument("--from", dest="source", default=None, help="source style, e.g. emotion=neutral,actor=A")
    p.add_argument("--strength", type=float, default=1.0, help="0..1 blend from source to target (default 1)")
    p.add_argument("--backend", choices=("onnx", "torch"), default="onnx", help="runtime (default onnx)")
    p.add_argument("--threads", type=int, default=None, help="onnxruntime threads (default: all cores)")
    p.add_argument("--format", default=None, help="output format (default: the input's)")
    p.add_argument("--lost", choices=POLICIES, default=DEFAULT_POLICY,
                   help="fill frames where tracking was lost for the network: interpolate (default), hold or error")
    p.add_argument("--reset-after", type=float, default=DEFAULT_RESET_AFTER,
                   help=f"a gap (seconds) between rows that starts from a fresh state, as facts live does "
                        f"(default {DEFAULT_RESET_AFTER:g})")
    p.add_argument("-o", "--out", type=Path, required=True, help="output file (one take) or folder (batch)")


def run(args: argparse.Namespace) -> int:
    from facts.export.backends import open_generator
    from facts.export.transfer import CLIP_SUFFIXES, parse_style, transfer_file
    from facts.toolkit.atomic import check_replaceable, protect_inputs
    from facts.toolkit.errors import FactsError
    from facts.toolkit.folder_lock import folder_lock
    from facts.toolkit.frame_grid import check_reset_after
    from facts.toolkit.manifest import is_manifest_file, output_path, read_manifest
    from facts.toolkit.progress import Progress

    check_reset_after(args.reset_after)
    target = parse_style(args.style)
    source = parse_style(args.source, "--from") if args.source else None
    if args.method is None and args.closures != "frame":
        raise FactsError("--closures sets how --method keeps closed lips closed; a model keeps them its own way "
                         "(facts info MODEL says how)")
    if args.method is None:
        performer = _performer(args)
        gen = open_generator(args.model, args.backend, args.threads)
        known_axes = {n for n, _ in gen.style_axes}

        def one(src: Path, dst: Path, src_style: dict[str, str] | None) -> None:
            transfer_file(src, dst, gen, target, src_style, args.strength, args.format, args.lost, args.reset_after,
                          performer)
        how = args.backend + (", relative to the reference's face" if performer is not None else "")
    else:
        one, known_axes = _statistical(args, target)
        how = {"offset": "mean offset", "moments": "moment matching", "spectral": "spectral matching"}[args.method]

    # (take, output, source style, where: how errors name it)
    jobs: list[tuple[Path, Path, dict[str, str] | None, str]] = []
    if args.input.is_dir():
        files = sorted(p for p in args.input.iterdir() if p.is_file() and p.suffix.lower() in CLIP_SUFFIXES)
        if not files:
            raise FactsError(f"{args.input}: no takes ({', '.join(CLIP_SUFFIXES)}) in this folder")
        jobs = [(p, args.out / p.name, source, "") for p in files]  # errors name the take's file
    elif args.input.is_file() and is_manifest_file(args.input):
        for row in read_manifest(args.input).rows:
            row_source = {k: v for k, v in row.styles.items() if k in known_axes}
            row_source.update(source or {})
            jobs.append((row.animation, output_path(args.out, row.take, row.animation.suffix), row_source or None,
                         f"{args.input}: line {row.line}, take {row.take!r}"))
    elif args.input.is_file():
        one(args.input, args.out, source)
        print(f"wrote {args.out} ({how}, style {args.style}, strength {args.strength:g})")
        return 0
    else:
        raise FactsError(f"{args.input}: no such take, folder or manifest")

    # One batch at a time per folder; no output may be a take of the batch (checked before any is written).
    roles = {src: where or "a take of the folder" for src, _, _, where in jobs}
    with folder_lock(args.out, "batch output folder"), protect_inputs(roles):
        for _, dst, _, _ in jobs:
            check_replaceable(dst)
        with Progress(len(jobs), "transfer", "takes") as bar:
            for src, dst, src_style, where in jobs:
                try:
                    one(src, dst, src_style)
                except FactsError as e:
                    if not where:
                        raise
                    raise FactsError(f"{where}: {e}") from None
                bar.update()
    print(f"wrote {len(jobs)} takes to {args.out}/ ({how}, style {args.style})")
    return 0


def _reference(args: argparse.Namespace, stats):
    """The reference take's frames (the statistics' controls) and style from ``--reference``/``--reference-style``,
    or ``(None, None)``."""
    from facts.export.transfer import model_columns, reference_style
    from facts.toolkit.errors import FactsError
    from facts.toolkit.formats import read_clip

    if args.reference_style is not None and args.reference is None:
        raise FactsError("--reference-style describes --reference: give the reference take too")
    if args.reference is None:
        return None, None
    style = reference_style(args.reference_style, stats.axes)
    clip = read_clip(args.reference, lost=args.lost)
    return clip.values[:, model_columns(clip, stats.controls)], style


def _performer(args: argparse.Namespace):
    """For ``--model``: the performer of ``--reference`` (which needs ``--statistics``), or None."""
    from facts.statistics.fit import read_statistics
    from facts.statistics.performer import Performer
    from facts.toolkit.errors import FactsError

    if args.reference_style is not None and args.reference is None:
        raise FactsError("--reference-style describes --reference: give the reference take too")
    if args.reference is None:
        if args.statistics is not None:
            raise FactsError("--statistics with --model is for --reference (a performer the training never saw); "
                             "give --reference TAKE too, or leave --statistics out")
        return None
    if args.statistics is None:
        raise FactsError("--reference with --model needs --statistics FILE, the statistics of the model's dataset "
                         "(facts fit-statistics DATASET writes one): they hold the training performers' face")
    stats = read_statistics(args.statistics)
    reference, style = _reference(args, stats)
    try:
        return Performer.of(stats, reference, style)
    except FactsError as e:
        raise FactsError(f"{args.reference}: {e}") from None


def _statistical(args: argparse.Namespace, target: dict[str, str]):
    """The per-take transfer by ``--method`` and the statistics' style axes."""
    from facts.export.transfer import statistics_file
    from facts.statistics.closure import ClosureKeeping
    from facts.statistics.fit import read_statistics
    from facts.toolkit.errors import FactsError

    if args.statistics is None:
        raise FactsError(f"--method {args.method} needs --statistics FILE (facts fit-statistics DATASET writes one)")
    stats = read_statistics(args.statistics)
    axes = {n: labels for n, labels in stats.axes}
    reference, reference_style = _reference(args, stats)

    closures = ClosureKeeping.on_speech(stats.rig, stats.controls) if args.closures == "take" else True

    def one(src: Path, dst: Path, src_style: dict[str, str] | None) -> None:
        statistics_file(src, dst, stats, args.method, target, src_style, args.strength, args.format, args.lost,
                        reference, reference_style, args.reset_after, closures)
    return one, set(axes)
