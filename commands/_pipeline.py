"""The whole FACTS pipeline as CLI stages, shared by ``facts demo`` and ``experiments/ablation.py``.

Every stage runs through :func:`facts.cli.main`, so what runs is exactly what a user types.
The three networks train with the shipped recipes (``recipes/viseme.toml``, ``style.toml``,
``stargan.toml``: :data:`RECIPES`) through ``--config``; :class:`Sizes` overrides only the
knobs that set how long it takes (corpus, network width and step counts): :data:`QUICK`
(about a minute, for tests), :data:`DEMO` (minutes on two CPU cores) and :data:`ABLATION`.
Stages: :func:`make_dataset` (``facts synth``, ``facts align --source textgrid``, ``facts
build-dataset`` with whole sentences held out so validation takes have their paired versions),
:func:`train_classifiers` (``facts train viseme`` and ``style-classifier``) and
:func:`train_stargan` (one mouth loss). A stage that fails raises
:class:`~facts.toolkit.errors.FactsError` naming the command.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from facts.toolkit.errors import FactsError

#: The shipped training recipes (TOML files for ``facts train --config``).
RECIPES = Path(__file__).resolve().parent.parent / "recipes"


@dataclass(frozen=True)
class Sizes:
    """How big each stage is (everything else comes from the recipes)."""

    sentences: int | None  # fixed sentence count (None: use minutes)
    minutes: float
    actors: int
    emotions: tuple[str, ...]
    holdout_sentences: float
    hidden: int
    blocks: int
    batch: int
    viseme_steps: int
    style_steps: int
    stargan_steps: int
    val_windows: int
    gan_hidden: int = 0  # the StarGAN's hidden width (0: ``hidden``); its steps cost the most


QUICK = Sizes(sentences=2, minutes=0.0, actors=2, emotions=("neutral", "happy"), holdout_sentences=1,
              hidden=16, blocks=1, batch=16, viseme_steps=30, style_steps=20, stargan_steps=20, val_windows=64)
# The recipes' network sizes and StarGAN steps; only the classifiers train shorter on the smaller corpus.
DEMO = Sizes(sentences=None, minutes=2.0, actors=2, emotions=("neutral", "happy", "sad"), holdout_sentences=0.2,
             hidden=64, blocks=1, batch=32, viseme_steps=1000, style_steps=300, stargan_steps=600, val_windows=256)
ABLATION = Sizes(sentences=None, minutes=2.0, actors=2, emotions=("neutral", "happy", "sad"), holdout_sentences=0.2,
                 hidden=64, blocks=1, batch=32, viseme_steps=1000, style_steps=300, stargan_steps=600, val_windows=128)


def cli(argv: list[str], log: list[tuple[str, float]] | None = None) -> None:
    """Run one ``facts`` command; raise :class:`FactsError` if it fails. Appends its wall time to ``log``."""
    from facts.cli import main

    print(f"\n$ facts {' '.join(argv)}", flush=True)
    t = time.perf_counter()
    status = main(argv)
    if log is not None:
        log.append((argv[0] if argv[0] != "train" else f"train {argv[1]}", time.perf_counter() - t))
    if status:
        raise FactsError(f"the pipeline stopped: `facts {' '.join(argv[:2])} ...` exited with status {status}")


def _net(sizes: Sizes, seed: int, recipe: str, hidden: int = 0) -> list[str]:
    return ["--config", str(RECIPES / recipe), f"seed={seed}", f"net.hidden={hidden or sizes.hidden}",
            f"net.enc_blocks={sizes.blocks}", f"net.dec_blocks={sizes.blocks}", f"batch_size={sizes.batch}",
            f"val.max_windows={sizes.val_windows}", "log.tensorboard=false", "device=cpu"]


def _schedule(steps: int) -> list[str]:
    every = max(1, steps // 4)
    return [f"steps={steps}", f"val.every={every}", f"ckpt.every={steps}", f"log.every={max(1, steps // 20)}"]


def make_dataset(root: Path, sizes: Sizes, seed: int = 0, log: list | None = None) -> tuple[Path, Path]:
    """Synthesise, align and build; return ``(manifest, dataset)`` under ``root``."""
    corpus, data = root / "corpus", root / "dataset"
    amount = ["--sentences", str(sizes.sentences)] if sizes.sentences else ["--minutes", f"{sizes.minutes:g}"]
    cli(["synth", "-o", str(corpus), *amount, "--actors", str(sizes.actors), "--emotions", ",".join(sizes.emotions),
         "--seed", str(seed), "--force"], log)
    manifest = corpus / "manifest.csv"
    cli(["align", "--manifest", str(manifest), "--source", "textgrid"], log)
    cli(["build-dataset", str(manifest), "-o", str(data), "--holdout-sentences", f"{sizes.holdout_sentences:g}",
         "--seed", str(seed), "--force"], log)
    return manifest, data


def train_classifiers(
    root: Path, data: Path, sizes: Sizes, seed: int = 0, log: list | None = None
) -> tuple[Path, Path]:
    """Train V and E; return their best checkpoints."""
    runs = root / "runs"
    cli(["train", "viseme", "--data", str(data), "--run", str(runs / "viseme"),
         *_net(sizes, seed, "viseme.toml"), *_schedule(sizes.viseme_steps)], log)
    cli(["train", "style-classifier", "--data", str(data), "--run", str(runs / "style"),
         *_net(sizes, seed, "style.toml"), *_schedule(sizes.style_steps)], log)
    return runs / "viseme" / "best.safetensors", runs / "style" / "best.safetensors"


def train_stargan(run: Path, data: Path, sizes: Sizes, viseme: Path, style: Path, mouth: str = "viseme",
                  seed: int = 0, log: list | None = None, overrides: tuple[str, ...] = ()) -> Path:
    """Train G and D (``recipes/stargan.toml``, then ``overrides``: ``key=value``) with mouth loss
    ``mouth``; return the final checkpoint."""
    cli(["train", "stargan", "--data", str(data), "--run", str(run),
         *_net(sizes, seed, "stargan.toml", sizes.gan_hidden),
         *_schedule(sizes.stargan_steps), f"loss.mouth={mouth}", f"viseme_checkpoint={viseme.resolve()}",
         f"style_checkpoint={style.resolve()}", *overrides], log)
    return run / "final.safetensors"
