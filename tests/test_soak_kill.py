"""A soak: ``kill -9`` a training run again and again, resume it each time, and end with the
uninterrupted run's weights.

Slow (a few minutes), so skipped unless ``FACTS_SOAK`` is set::

    FACTS_SOAK=1 pytest -s tests/test_soak_kill.py          # 50 kills
    FACTS_SOAK=1 FACTS_SOAK_KILLS=200 pytest -s tests/test_soak_kill.py

``facts train stargan`` (tiny networks, a checkpoint every 2 steps, validation and ``best``
every 25) runs in a subprocess that is killed with SIGKILL at a random point (seeded), then
started again with ``--resume`` (from scratch while it has no checkpoint), until the kills are
done; a last run finishes it. A fifth of the kills come at a random time of start-up and
resuming, the others a random time after the run's first new training step, among the steps,
validation passes and checkpoint saves (a save is about a quarter of a step's time here, so
several kills land in one). After each kill the run folder tells where it landed: a temporary of
the killed process, during a write; a step's state without its weights, between a pair's two
files. At the end ``final`` and ``best`` hold the uninterrupted run's tensors exactly, the
metrics rows are the same (but their times), the same step checkpoints are kept and no
temporary is left. The summary is printed (``-s``).
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import torch
from test_train_trainer import CPU, TINY, single_thread, write_synthetic_store

from facts.datasets.store import open_dataset
from facts.train.checkpoint import load_checkpoint
from facts.train.config import load_config
from facts.train.run_dir import RunDir
from facts.train.train_viseme import VisemeTrainer

pytestmark = pytest.mark.skipif(not os.environ.get("FACTS_SOAK"), reason="a soak of minutes: set FACTS_SOAK=1")

KILLS = int(os.environ.get("FACTS_SOAK_KILLS", "50"))
STEPS = 600
SETTINGS = TINY + ["ckpt.every=2", "ckpt.keep_last=2", "val.every=25", "log.every=1", "gan.n_critic=2",
                   "gan.ema_decay=0.9", "threads=1", "device=cpu"]


def command(data: Path, run: Path, viseme: Path) -> list[str]:
    resume = ["--resume"] if RunDir(run).latest() is not None else []
    return [sys.executable, "-m", "facts", "train", "stargan", "--data", str(data), "--run", str(run), *resume,
            *SETTINGS, f"steps={STEPS}", f"viseme_checkpoint={viseme}"]


def start(argv: list[str]) -> subprocess.Popen:
    return subprocess.Popen(argv, env={**os.environ, "FACTS_NO_PROGRESS": "1"}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


def lone_states(run: Path) -> set[str]:
    """Step states without their weights: a save (or a prune) cut between a pair's two files."""
    folder = run / "checkpoints"
    return {p.name for p in folder.glob("step-*.state.pt")
            if not p.with_name(p.name.replace(".state.pt", ".safetensors")).exists()} if folder.is_dir() else set()


def landed(run: Path, pid: int, lone_before: set[str], trained: bool) -> str:
    """Where a kill of process ``pid`` landed, from what it left in ``run`` (``trained``: whether it
    had logged a training step)."""
    temps = [p.name for folder in (run, run / "checkpoints") if folder.is_dir()
             for p in folder.iterdir() if f".tmp-{pid}-" in p.name]
    if temps:
        name = temps[0].split(".tmp-")[0].lstrip(".")
        return "saving: writing " + ("a step's " + name.split(".", 1)[1] if name.startswith("step-") else name)
    if lone_states(run) - lone_before:
        return "saving: between a step's state and its weights"
    return "training: steps, validation, the rest of a save" if trained else "starting: start-up, resuming"


def logged_since(run: Path, since: float) -> bool:
    """Whether the run's last metrics row was written after ``since`` (a training step was logged)."""
    metrics = run / "metrics.jsonl"
    lines = metrics.read_text().splitlines() if metrics.is_file() else []
    try:
        return bool(lines) and json.loads(lines[-1])["time"] > since
    except ValueError:  # a row being appended
        return False


def training(p: subprocess.Popen, run: Path, since: float) -> bool:
    """Wait until process ``p`` logs a training step after ``since``; False when it exits first."""
    while p.poll() is None:
        if logged_since(run, since):
            return True
        time.sleep(0.01)
    return False


def rows(run: Path) -> list[dict]:
    return [{k: v for k, v in json.loads(line).items() if k != "time"}
            for line in (run / "metrics.jsonl").read_text().splitlines()]


def same_tensors(a: Path, b: Path) -> bool:
    ta, tb = load_checkpoint(a).tensors, load_checkpoint(b).tensors
    return ta.keys() == tb.keys() and all(torch.equal(ta[k], tb[k]) for k in ta)


def test_kill_9_again_and_again_ends_with_the_uninterrupted_weights(tmp_path, capsys):
    store = open_dataset(write_synthetic_store(tmp_path / "ds", n_takes=8, frames=90))
    with single_thread():
        VisemeTrainer(load_config(None, TINY + ["steps=5", "val.every=0"]), store, tmp_path / "v", CPU).fit()
    viseme = tmp_path / "v" / "final.safetensors"
    began = time.monotonic()

    straight = tmp_path / "straight"
    t0 = time.monotonic()
    p = start(command(store.path, straight, viseme))
    assert p.wait() == 0, p.stderr.read()
    full = time.monotonic() - t0

    rng = random.Random(0)
    run = tmp_path / "killed"
    where: Counter[str] = Counter()
    lives = 0
    # A life trains at most a second (some 20 steps), so the kills spread over the run's first
    # part and a last life is left to finish it.
    while sum(where.values()) < KILLS:
        lives += 1
        lone = lone_states(run)
        began_life = time.time()
        p = start(command(store.path, run, viseme))
        trained = False
        try:
            if rng.random() < 0.2:
                p.wait(timeout=rng.uniform(0.0, 3.0))
            elif training(p, run, began_life):
                trained = True
                p.wait(timeout=rng.uniform(0.0, 1.0))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            where[landed(run, p.pid, lone, trained or logged_since(run, began_life))] += 1
            continue
        assert p.returncode == 0, p.stderr.read()
        break  # it finished before the kill
    lives += 1
    p = start(command(store.path, run, viseme))
    assert p.wait() == 0, p.stderr.read()
    took = time.monotonic() - began

    saving = sum(n for k, n in where.items() if k.startswith("saving"))
    equal = same_tensors(run / "final.safetensors", straight / "final.safetensors")
    with capsys.disabled():
        print(f"\nsoak: {sum(where.values())} kills over {lives} runs in {took:.0f} s (the uninterrupted run: "
              f"{full:.0f} s); {saving} landed while saving a checkpoint; final weights equal: {equal}")
        for k, n in sorted(where.items()):
            print(f"  {n:3d} {k}")
    assert sum(where.values()) == KILLS
    assert equal and same_tensors(run / "best.safetensors", straight / "best.safetensors")
    assert rows(run) == rows(straight)
    assert RunDir(run).steps() == RunDir(straight).steps()
    assert not [p for p in run.rglob("*") if ".tmp-" in p.name]
