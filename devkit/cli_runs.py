"""Running the facts CLI from a development script, one command after another, into a log.

:func:`run_facts` runs ``python -m facts ARGS`` with one thread and no progress bars, appends the
command and its output to a log file, and stops the script with the log's tail when it fails;
:func:`run_tag` names a recipe and its overrides, so that work folders of different settings stay
apart; :func:`trained_export` trains and exports a StarGAN once; :func:`merged_results` adds a
run's results to the JSON file earlier runs of other seeds or folds wrote (two processes of one
experiment, each on some folds, may finish at once: the file is updated under a lock and replaced
whole); :func:`add_work_folders` and :func:`work_folds` are the ``-o``/``--protocol`` arguments of
the scripts that read ``experiments/real_takes.py``'s work folders and the folds found there.
Raises :class:`SystemExit` on a failed command, or for work folders without folds.
"""

from __future__ import annotations

import argparse
import fcntl
import hashlib
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from facts.toolkit.atomic import atomic_file


def run_facts(args: list[str], log: Path) -> None:
    """Run one facts CLI command, appending its output to ``log``; fail loudly with its tail."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "FACTS_NO_PROGRESS": "1"}
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a", encoding="utf-8") as f:
        f.write("$ facts " + " ".join(args) + "\n")
        f.flush()
        done = subprocess.run([sys.executable, "-m", "facts", *args], stdout=f, stderr=subprocess.STDOUT, env=env,
                              check=False)
    if done.returncode != 0:
        tail = log.read_text(encoding="utf-8").splitlines()[-15:]
        raise SystemExit("facts " + " ".join(args[:2]) + " failed:\n" + "\n".join(tail))


def run_tag(recipe: Path, overrides: list[str]) -> str:
    """``STEM-HASH``: the recipe file's stem and 8 hex digits of a hash of its text and ``overrides``."""
    text = recipe.read_text(encoding="utf-8") + "\n".join(overrides)
    return recipe.stem + "-" + hashlib.sha256(text.encode()).hexdigest()[:8]


def trained_export(ds: Path, run: Path, recipe: Path, seed: int, overrides: list[str], log: Path) -> Path:
    """The ONNX export of a StarGAN trained on dataset ``ds`` in ``run`` with ``recipe`` (and
    ``overrides``) from ``seed``, training and exporting only what is not there yet."""
    g = run / "g" / "final.safetensors"
    if not g.is_file():
        run_facts(["train", "stargan", "--data", str(ds), "--run", str(g.parent), "--config", str(recipe),
                   f"seed={seed}", "threads=1", *overrides], log)
    onnx = run / "g.v1.onnx"
    if not onnx.is_file():
        run_facts(["export-onnx", str(g), "-o", str(run / "g.onnx")], log)
    return onnx


def merged_results(path: Path, merge: Callable[[dict[str, Any] | None], dict[str, Any]]) -> dict[str, Any]:
    """Write ``merge(what path holds, or None)`` to the JSON file ``path`` and return it; the read and
    the write hold an exclusive lock on ``path`` + ``.lock``, so runs that finish together each keep
    their part."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        old = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None
        new = merge(old)
        with atomic_file(path) as tmp:
            tmp.write_text(json.dumps(new, indent=1, default=float) + "\n", encoding="utf-8")
    return new


def add_work_folders(ap: argparse.ArgumentParser) -> None:
    """``-o/--out`` (repeatable) and ``--protocol``: ``experiments/real_takes.py``'s work folders and protocol."""
    ap.add_argument("-o", "--out", type=Path, action="append",
                    help="experiments/real_takes.py's work folder (again for each, when its folds ran in "
                         "several; default out/real-takes)")
    ap.add_argument("--protocol", choices=("split", "loto"), default="split")


def work_folds(args: argparse.Namespace) -> list[Path]:
    """The folds (folders with a ``held-out.csv``) of :func:`add_work_folders`' arguments, sorted."""
    outs = args.out or [Path("out/real-takes")]
    folds = sorted(p for out in outs for p in (out / args.protocol).glob("*") if (p / "held-out.csv").is_file())
    if not folds:
        raise SystemExit(f"{', '.join(str(o / args.protocol) for o in outs)}: no folds; run "
                         "experiments/real_takes.py with that -o first")
    return folds
