"""``facts synth``: a synthetic paired speech-animation corpus with known ground truth."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from facts.synth.styles import DEFAULT_STYLES, STYLE_SETS

NAME = "synth"
HELP = "synthesise a paired speech-animation corpus (every sentence in every actor x emotion)"
DESCRIPTION = """\
Speak sentences with espeak-ng and animate an ARKit face for each (actor, emotion) style:
lip-synced articulation (coarticulated visemes; lips always close for p b m), blinks,
glances, brow emphasis and head motion, with each emotion's expression and energy and each
actor's habits. The default styles (--styles expressive) depend on the content: emotions
scale and retime articulation, the smile gives way to rounding and closure, actors have
habits tied to phone classes, blinks and brows change timing; --styles classic gives the
first version's mostly constant-offset styles. Every sentence is rendered in every style from
shared content, so each take's true version in any other style exists (same pair_group) and
their frames correspond through the stored time warps.

Per take it writes a Live Link Face CSV (60 Hz), a 16 kHz WAV, a TextGrid with the true
phones (recogniser inventory tokens) and words, and a warp file; plus manifest.csv (which
`facts align --manifest` and `facts build-dataset` read directly) and corpus.json. The same
options give the same bytes. The folder appears only when complete; --force replaces one.

examples:
  facts synth -o corpus/                                   2 minutes, 3 actors, 3 emotions
  facts synth -o corpus/ --actors 3 --emotions neutral,happy,sad --minutes 30 --seed 0
  facts synth -o tiny/ --actors 2 --emotions neutral,angry --sentences 4
  facts synth -o mine/ --text-file my_sentences.txt        one sentence per line
  facts synth -o old/ --styles classic                     the first version's styles
"""


def _emotions(text: str) -> tuple[str, ...]:
    names = tuple(e.strip() for e in text.split(",") if e.strip())
    if not names:
        raise argparse.ArgumentTypeError("expected a comma-separated list such as neutral,happy,sad")
    return names


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--out", type=Path, required=True, help="corpus folder to write")
    p.add_argument("--actors", type=int, default=3,
                   help="number of actors (default: 3; five are hand-made, more are drawn from --seed)")
    p.add_argument("--emotions", type=_emotions, default=("neutral", "happy", "sad"),
                   help="comma-separated: neutral, happy, sad, angry (default: neutral,happy,sad)")
    p.add_argument("--minutes", type=float, default=2.0, help="total length of all takes, in minutes (default: 2)")
    p.add_argument("--sentences", type=int, default=None, help="use exactly N sentences instead of --minutes")
    p.add_argument("--text-file", type=Path, default=None,
                   help="speak these sentences (UTF-8, one per line) instead of the built-in ones")
    p.add_argument("--seed", type=int, default=0,
                   help="seed for sentence order, actors beyond five and motion (default: 0)")
    p.add_argument("--styles", choices=tuple(STYLE_SETS), default=DEFAULT_STYLES,
                   help="style set: expressive (content-dependent, default) or classic (mostly constant offsets)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes (default: CPU count; the output is the same)")
    p.add_argument("--force", action="store_true", help="replace an existing output folder")


def run(args: argparse.Namespace) -> int:
    from facts.synth.corpus import build_corpus
    from facts.toolkit.errors import FactsError
    from facts.toolkit.json_input import read_json

    texts = None
    if args.text_file is not None:
        try:
            texts = args.text_file.read_text(encoding="utf-8-sig").splitlines()
        except (OSError, UnicodeDecodeError) as e:
            raise FactsError(f"{args.text_file}: cannot read the sentences ({e})") from None
    manifest = build_corpus(
        args.out,
        actors=args.actors,
        emotions=args.emotions,
        minutes=args.minutes,
        sentences=args.sentences,
        seed=args.seed,
        workers=args.workers or os.cpu_count() or 1,
        overwrite=args.force,
        texts=texts,
        styles=args.styles,
    )
    info = read_json(manifest.parent / "corpus.json", "corpus description")
    print(
        f"wrote {info['takes']} takes ({info['seconds'] / 60:.1f} min) of {len(info['sentences'])} sentences "
        f"x {len(info['actors'])} actors x {len(info['emotions'])} emotions ({info['styles']} styles)"
        f" to {manifest.parent}"
    )
    print(f"manifest: {manifest}")
    return 0
