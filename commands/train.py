"""``facts train viseme|stargan|style-classifier``: train a model on a dataset store."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

NAME = "train"
HELP = "train the viseme classifier, the style classifier or the StarGAN"
DESCRIPTION = """\
Train one of the FACTS networks on a dataset built by `facts build-dataset`.

  viseme            the viseme classifier V: per-frame visemes from animation alone; the
                    StarGAN's viseme-preserving loss needs it, so train it first
  style-classifier  the style classifier E: recognises styles on real data; only used to
                    measure how well the StarGAN transfers style (optional)
  stargan           the generator G and discriminator D (the style transfer itself)

Settings come from the defaults (the paper's: hidden 256, dropout 0.4, batch 32, T 30,
Adam 1e-4; StarGAN's where the paper is silent), then --config FILE.toml, then KEY=VALUE
overrides with dotted keys (optim.lr=3e-4, net.hidden=128, loss.mouth=cosine, steps=20000).
The merged configuration is saved as RUN/config.toml; metrics go to RUN/metrics.jsonl;
checkpoints to RUN/checkpoints/ plus RUN/best.safetensors and RUN/final.safetensors.
Ctrl-C saves a checkpoint; --resume continues from the latest one exactly (--resume-from
names another), with RUN/config.toml as the base configuration unless --config is given.
On a small or busy CPU, threads=1 is often several times faster than torch's default.

Several GPUs (torchrun would take --run for its own --run-path, so spell it --run-dir):
  torchrun --nproc-per-node 4 "$(which facts)" train stargan --data ds --run-dir runs/g ...

examples:
  facts train viseme --data ds --run runs/v steps=20000
  facts train style-classifier --data ds --run runs/e steps=5000
  facts train stargan --data ds --run runs/g viseme_checkpoint=runs/v/best.safetensors \\
      style_checkpoint=runs/e/best.safetensors gan.ema_decay=0.999
  facts train stargan --data ds --run runs/g --resume
  facts train stargan --data ds-real --run runs/g-real --config recipes/real-emotion.toml \\
      viseme_checkpoint=runs/v-synth/final.safetensors
                    (takes without audio: V from another dataset of the same rig, such as a
                    facts synth corpus; its controls are matched by name)
"""

MODELS = ("viseme", "stargan", "style-classifier")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``facts train``."""
    parser.add_argument("model", choices=MODELS, help="which network to train")
    parser.add_argument("--data", required=True, type=Path, metavar="DATASET_DIR",
                        help="dataset store (facts build-dataset)")
    parser.add_argument("--run", "--run-dir", dest="run", required=True, metavar="RUN_DIR",
                        help="run directory for config, metrics and checkpoints")
    # A string, not type=Path: the CLI protects path options as inputs, and a run rewrites its
    # own config.toml, which may well be the file given here.
    parser.add_argument("--config", metavar="CFG.toml",
                        help="TOML configuration file (see the keys in RUN/config.toml)")
    parser.add_argument("--resume", action="store_true", help="continue the run from its latest checkpoint")
    parser.add_argument("--resume-from", metavar="CKPT", help="continue the run from this step checkpoint")
    parser.add_argument("--mesh", type=Path, metavar="MESH_DIR",
                        help="face mesh for loss.lambda_closure's lip gap (default: the bundled ARKit face)")
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="configuration overrides, e.g. optim.lr=3e-4")
    _collect_overrides_anywhere(parser)


def _collect_overrides_anywhere(parser: argparse.ArgumentParser) -> None:
    """Let KEY=VALUE overrides stand anywhere on the line, not only right after the model.

    argparse fills a positional list only from the words directly after the previous
    positional, so ``--data D steps=5`` would leave ``steps=5`` unrecognised. The parent
    parser asks this subparser for ``parse_known_args``; the wrapper moves leftover
    ``KEY=VALUE`` words (in order) into ``overrides``.
    """
    inner = parser.parse_known_args

    def parse_known_args(args=None, namespace=None):
        ns, extras = inner(args, namespace)
        late = [a for a in extras if "=" in a and not a.startswith("-")]
        ns.overrides = list(getattr(ns, "overrides", None) or []) + late
        return ns, [a for a in extras if a not in late]

    parser.parse_known_args = parse_known_args


def run(args: argparse.Namespace) -> int:
    """Train; print where the final checkpoint is (one run at a time per run folder)."""
    import os

    from facts.toolkit.folder_lock import folder_lock

    # torchrun's other ranks write nothing: only the main process holds the run's lock.
    with folder_lock(args.run, "training run", enabled=int(os.environ.get("RANK", "0")) == 0):
        return _train(args)


def _train(args: argparse.Namespace) -> int:
    from facts.datasets.store import open_dataset
    from facts.toolkit.errors import FactsError
    from facts.toolkit.input_files import check_input
    from facts.train.config import load_config
    from facts.train.run_dir import RunDir
    from facts.train.train_stargan import StarGANTrainer
    from facts.train.train_style import StyleTrainer
    from facts.train.train_viseme import VisemeTrainer
    from facts.train.trainer import end_env

    run_dir = RunDir(args.run)
    base = args.config
    if base is not None:
        check_input(base, "configuration file")
    resuming = bool(args.resume or args.resume_from)
    if base is None and resuming and run_dir.config.is_file():
        base = run_dir.config
    cfg = load_config(base, args.overrides)
    if not resuming and run_dir.latest() is not None:
        raise FactsError(f"{run_dir.path}: already holds checkpoints; pass --resume to continue it, "
                         "or choose another --run")
    store = open_dataset(args.data)
    cls = {"viseme": VisemeTrainer, "stargan": StarGANTrainer, "style-classifier": StyleTrainer}[args.model]
    if args.model == "stargan":
        gap, note = _lip_gap(cfg, store, args.mesh)
        trainer = cls(cfg, store, run_dir.path, lip_gap=gap)
        if note and trainer.env.is_main:
            print(note)
    else:
        trainer = cls(cfg, store, run_dir.path)
    try:
        if resuming:
            resumed = trainer.resume(Path(args.resume_from) if args.resume_from else None)
            if trainer.env.is_main:
                print(f"resumed from {resumed} at step {trainer.step}")
        final = trainer.fit()
    except BaseException:
        end_env(trainer.env, finished=False)
        raise
    end_env(trainer.env, finished=True)
    if final is not None:
        print(f"final checkpoint: {run_dir.final}")
        if run_dir.best.is_file() and trainer.best is not None:
            print(f"best checkpoint: {run_dir.best} ({trainer.best_key()[0]} {trainer.best:.4g})")
        elif run_dir.best.is_file():
            print(f"best checkpoint: {run_dir.best} (no validation metric: a copy of the final checkpoint)")
    return 0


def _lip_gap(cfg: Any, store: Any, mesh_dir: Path | None) -> tuple[Any, str]:
    """The face mesh's linear lip gap for ``store``'s controls when ``loss.lambda_closure`` or
    ``net.keep_closures`` needs it (else None), and a line to print about it (or "").

    On a rig the mesh cannot tell the lips' gap from (MetaHuman controls, a custom rig, without a
    ``--mesh`` of that face) ``net.keep_closures`` is turned off for the run, and the line says so,
    as ``facts fit-statistics`` does, so a recipe that keeps closures still trains there;
    ``loss.lambda_closure`` cannot do without it (:class:`FactsError`).
    Computed here because ``train`` sits below ``render`` and ``evaluation``.
    """
    if cfg.loss.lambda_closure <= 0 and not cfg.net.keep_closures:
        return None, ""
    from facts.evaluation.metrics import lip_gap_for
    from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
    from facts.toolkit.errors import FactsError
    gap, why = lip_gap_for(BlendshapeMesh.load(mesh_dir or default_mesh_dir()), tuple(store.control_names))
    if gap is None:
        if cfg.loss.lambda_closure > 0:
            raise FactsError(f"loss.lambda_closure needs the lips' gap, and {why}")
        cfg.net.keep_closures = False
        cfg.net.closure_quantile = 0.0
        cfg.net.closure_group = ""
        return None, f"closures: not kept ({why}); net.keep_closures is off for this run"
    return gap, ""
