"""``facts align``: per-animation-frame phoneme and viseme probabilities for takes."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from facts.phonemes.sources.align_job import SOURCES

NAME = "align"
HELP = "phoneme/viseme probabilities at each animation frame (recogniser, TextGrid or aligner)"
DESCRIPTION = """\
Work out which phone (and so which of the 16 visemes) is being spoken at every frame of an
animation, and write an aligned .npz that `facts build-dataset` reads.

Phone sources:
  --model phonemes.onnx        the neural phoneme recogniser (see `facts export-phoneme-model`):
                               its 50 Hz log-probabilities are interpolated linearly to the
                               animation frames (a 50 Hz frame stands for its window centre,
                               20n + 12.5 ms; animation frame i is at i / fps)
  --textgrid take.TextGrid     phones from a Praat TextGrid tier (AUDIO not needed)
  --aligner pocketsphinx       forced alignment of --transcript / --transcript-file

Blank frames (the recogniser says "no new phone" on most frames): --policy hold keeps the
last phone for up to --hold seconds unless the audio falls below --silence-db; --policy
renorm drops the blank and renormalises every frame over phones.

Audio and animation share a clock: --offset S says the audio starts S seconds after the
animation's first frame. Audio is padded with silence or cut to the animation's length;
a mismatch larger than --tolerance is reported.

Batch mode: --manifest takes.csv aligns every take (or one --shard K/N of them) to its row's
`aligned` path, skipping takes whose output already has the same inputs and options. Rows
without one are written to -o DIR, with DIR/<manifest>-aligned.csv, the manifest with that
column filled, for build-dataset. The source is --source (default: from the flags given);
TextGrids come from the `textgrid` column, transcripts from `transcript` (else `sentence`), offsets from `offset`.

examples:
  facts align take.wav take.csv --model models/phonemes.onnx -o take.aligned.npz
  facts align take.csv --textgrid take.TextGrid -o take.aligned.npz
  facts align take.wav take.csv --aligner pocketsphinx --transcript "the cat sat" -o t.npz
  facts align --manifest takes.csv --model models/phonemes.onnx --workers 2 --shard 1/4
  facts align --manifest takes.csv --source textgrid -o aligned/   # then: build-dataset aligned/takes-aligned.csv
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("paths", nargs="*", type=Path, metavar="AUDIO ANIMATION",
                   help="audio then animation (animation alone with --textgrid)")
    p.add_argument("-o", "--output", type=Path,
                   help="aligned .npz to write (batch mode: folder for rows without 'aligned')")
    p.add_argument("--fps", type=float, help="animation frame rate, for files that do not give one")
    p.add_argument("--offset", type=float, default=None,
                   help="seconds after the animation's start at which the audio starts")
    p.add_argument("--tolerance", type=float, default=0.1,
                   help="length mismatch (s) beyond which to warn (default 0.1)")
    g = p.add_argument_group("recogniser")
    g.add_argument("--model", type=Path, help="ONNX phoneme recogniser (vocab.json beside it is used)")
    g.add_argument("--vocab", type=Path, help="vocabulary JSON, instead of the one beside the model")
    g.add_argument("--policy", choices=("hold", "renorm"), default="hold", help="blank-frame policy (default hold)")
    g.add_argument("--hold", type=float, default=0.25,
                   help="hold a phone through blank frames this long (s, default 0.25)")
    g.add_argument("--silence-db", type=float, default=-60.0, help="dBFS below which held frames are sil (default -60)")
    g.add_argument("--no-silence-floor", action="store_true", help="hold phones whatever the audio level")
    g.add_argument("--chunk", type=float, default=20.0, help="seconds of audio per model run (default 20)")
    g.add_argument("--context", type=float, default=1.0, help="seconds of context either side of a chunk (default 1)")
    g.add_argument("--threads", type=int, help="onnxruntime threads (default: all cores)")
    g.add_argument("--provider", choices=("auto", "cpu", "cuda"), default="auto",
                   help="execution provider (default auto)")
    g = p.add_argument_group("other phone sources")
    g.add_argument("--textgrid", type=Path, help="phones from this TextGrid")
    g.add_argument("--tier", default="phones", help="TextGrid tier holding phones (default 'phones')")
    g.add_argument("--aligner", choices=("pocketsphinx",), help="forced alignment of a transcript")
    g.add_argument("--transcript", help="what is said")
    g.add_argument("--transcript-file", type=Path, help="file holding what is said")
    g.add_argument("--pronounce", action="append", default=[], metavar='WORD="K AE T"',
                   help="ARPAbet pronunciation (repeatable)")
    g = p.add_argument_group("batch")
    g.add_argument("--manifest", type=Path, help="align every take of this manifest")
    g.add_argument("--source", choices=SOURCES, help="phone source in batch mode")
    g.add_argument("--workers", type=int, default=1, help="takes aligned at once (threads sharing one model)")
    g.add_argument("--shard", help="K/N: only every N-th take, starting with the K-th")
    g.add_argument("--force", action="store_true", help="re-align takes that are already up to date")


def _pronunciations(items: list[str]):
    from facts.toolkit.errors import FactsError

    out = {}
    for item in items:
        word, sep, phones = item.partition("=")
        if not sep or not word.strip() or not phones.strip():
            raise FactsError(f"--pronounce {item!r}: expected WORD=\"PH ON ES\"")
        out[word.strip()] = phones.strip().strip('"')
    return out


def _source_kind(args: argparse.Namespace) -> str:
    from facts.toolkit.errors import FactsError

    given = [k for k, on in (("textgrid", args.textgrid is not None), ("pocketsphinx", args.aligner is not None),
                             ("onnx", args.model is not None)) if on]
    if args.source:
        return args.source
    if len(given) > 1:
        raise FactsError(f"give one phone source, not {' and '.join(given)} (or choose with --source)")
    if not given:
        raise FactsError("choose a phone source: --model phonemes.onnx, --textgrid FILE or --aligner pocketsphinx")
    return given[0]


def _make_source(kind: str, args: argparse.Namespace):
    from facts.phonemes.inventory import inventory_for_model, load_inventory
    from facts.phonemes.sources.align_job import OnnxSource, PocketsphinxSource, TextGridSource
    from facts.toolkit.errors import FactsError

    if kind == "onnx":
        from facts.phonemes.posterior import PosteriorOptions
        from facts.phonemes.recogniser import Recogniser

        if args.model is None:
            raise FactsError("the onnx source needs --model phonemes.onnx")
        if not args.model.is_file():
            raise FactsError(f"{args.model}: no such model file")
        inventory = inventory_for_model(args.model, args.vocab)
        rec = Recogniser(args.model, inventory, threads=args.threads, provider=args.provider,
                         chunk_s=args.chunk, context_s=args.context)
        silence = None if args.no_silence_floor else args.silence_db
        # one take: a progress bar over its chunks; a batch has its own bar over takes
        return OnnxSource(rec, PosteriorOptions(args.policy, args.hold, silence), show_progress=args.manifest is None)
    inventory = load_inventory(args.vocab) if args.vocab else load_inventory()
    if kind == "textgrid":
        return TextGridSource(inventory, args.tier)
    return PocketsphinxSource(inventory, _pronunciations(args.pronounce))


def _transcript(args: argparse.Namespace) -> str | None:
    from facts.toolkit.errors import FactsError

    if args.transcript is not None and args.transcript_file is not None:
        raise FactsError("give --transcript or --transcript-file, not both")
    if args.transcript_file is not None:
        try:
            return args.transcript_file.read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError) as e:
            raise FactsError(f"{args.transcript_file}: cannot read the transcript ({e})") from None
    return args.transcript


def _warn(take: str, message: str) -> None:
    print(f"facts align: warning: {take}: {message}", file=sys.stderr)


def _run_single(args: argparse.Namespace) -> int:
    from facts.phonemes.aligned import write_aligned
    from facts.phonemes.sources.align_job import AlignOptions, TakeInputs, align_take
    from facts.toolkit.errors import FactsError

    kind = _source_kind(args)
    paths = list(args.paths)
    if kind == "textgrid" and len(paths) == 1:
        audio, animation = None, paths[0]
    elif len(paths) == 2:
        audio, animation = paths
    else:
        raise FactsError("give AUDIO ANIMATION (or ANIMATION alone with --textgrid), or --manifest")
    if args.output is None:
        raise FactsError("give -o OUT.npz for the aligned take")
    transcript = _transcript(args)
    source = _make_source(kind, args)
    inputs = TakeInputs(
        take=Path(animation).stem,
        animation=Path(animation),
        output=args.output,
        audio=Path(audio) if audio else None,
        textgrid=args.textgrid,
        transcript=transcript,
        offset_s=args.offset or 0.0,
    )
    result = align_take(inputs, source, AlignOptions(fps=args.fps, tolerance_s=args.tolerance))
    for w in result.warnings:
        _warn(inputs.take, w)
    write_aligned(args.output, result.take)
    ids = result.take.viseme_ids()
    print(f"wrote {args.output}: {result.take.n_frames} frames at {result.take.fps:g} fps from {source.name}, "
          f"{int((ids != 0).sum())} frames not sil")
    return 0


def _run_batch(args: argparse.Namespace) -> int:
    from facts.phonemes.sources.align_job import AlignOptions, align_manifest, parse_shard
    from facts.toolkit.errors import FactsError

    if args.paths:
        raise FactsError("--manifest takes its inputs from the manifest; drop the AUDIO/ANIMATION paths")
    for flag, value in (("--offset", args.offset), ("--textgrid", args.textgrid), ("--transcript", args.transcript),
                        ("--transcript-file", args.transcript_file)):
        if value is not None:
            raise FactsError(f"{flag} is per take in batch mode: use the manifest's column instead")
    if args.source is None and args.textgrid is None and args.aligner is None and args.model is None:
        raise FactsError("choose a phone source: --source textgrid, --model phonemes.onnx or --aligner pocketsphinx")
    kind = _source_kind(args)
    shard = parse_shard(args.shard) if args.shard else None
    source = _make_source(kind, args)
    summary = align_manifest(args.manifest, source, AlignOptions(fps=args.fps, tolerance_s=args.tolerance),
                             workers=args.workers, shard=shard, force=args.force, out_dir=args.output)
    for take, w in summary.warnings:
        _warn(take, w)
    for take, message in summary.failed:
        print(f"facts align: error: {take}: {message}", file=sys.stderr)
    print(f"aligned {len(summary.written)} takes, {len(summary.skipped)} already up to date, "
          f"{len(summary.failed)} failed")
    if summary.manifest is not None:
        print(f"wrote {summary.manifest}: the manifest with its 'aligned' column filled; build the dataset from it")
    return 1 if summary.failed else 0


def run(args: argparse.Namespace) -> int:
    if args.manifest is not None:
        return _run_batch(args)
    return _run_single(args)
