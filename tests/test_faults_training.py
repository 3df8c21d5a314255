"""Faults of training: hostile sizes in a configuration or a checkpoint header, header fields of
the wrong type or range, normalisation statistics that make a control non-finite, a resume state
that is a pickle, SIGTERM, a second writer through the library, and a data-parallel rank that
fails.

Each is refused in one line naming the file (or the setting) and what is wrong, exit status 1,
with nothing half-written; SIGTERM saves a checkpoint as Ctrl-C does.
"""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from test_checkpoint import _rewrite_header
from test_faults import hidden, one_line_error
from test_faults_outputs import _holder
from test_train_parallel import SETTINGS, finish, start_ranks
from test_train_trainer import CPU, TINY, single_thread, write_synthetic_store

from facts.cli import main
from facts.datasets.store import FRAMES, TAKES, TakeTable, open_dataset, windows_file, write_store
from facts.devkit.tiny_models import make_checkpoint
from facts.toolkit import limits
from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.folder_lock import LOCK_NAME, folder_lock
from facts.train.checkpoint import load_checkpoint
from facts.train.config import ConfigError, load_config
from facts.train.run_dir import RunDir
from facts.train.train_viseme import VisemeTrainer
from facts.train.trainer import Interrupted


@pytest.fixture(scope="module")
def ds(tmp_path_factory) -> Path:
    return write_synthetic_store(tmp_path_factory.mktemp("ds") / "ds", n_takes=6, frames=60)


def train_argv(data: Path, run: Path, *extra: str) -> list[str]:
    return ["train", "viseme", "--data", str(data), "--run", str(run), *TINY, "val.every=0", "threads=1", *extra]


# -- network sizes that would allocate terabytes ----------------------------------------------------------------

@pytest.mark.parametrize("settings,named", [
    (["net.hidden=100000000"], "override 'net.hidden=100000000': net.hidden = 100000000 makes networks of at least"),
    (["net.enc_blocks=100000000"], "net.enc_blocks = 100000000 makes networks of at least"),
    (["net.hidden=1", f"net.dec_blocks={limits.MAX_NETWORK_BLOCKS}"], "residual blocks, more than the 256"),
])
def test_a_network_size_past_the_bound_is_one_line(ds, tmp_path, capsys, settings, named):
    run = tmp_path / "r"
    assert main(train_argv(ds, run, *settings)) == 1
    line = one_line_error(capsys, "train")
    assert named in line and "facts builds" in line
    assert not run.exists()


def test_a_configuration_file_with_a_hostile_size_is_named(tmp_path):
    cfg = tmp_path / "big.toml"
    cfg.write_text("[net]\nhidden = 100000000\n")
    with pytest.raises(ConfigError, match=r"big\.toml: net\.hidden = 100000000 makes networks of at least 1\.4e\+17 "
                                          r"parameters \(560 PB of float32 weights\), more than the 2\.68e\+08"):
        load_config(cfg)
    with pytest.raises(ConfigError, match=r"big\.toml: net\.hidden = 100000000 makes"):
        load_config(cfg, ["net.enc_blocks=3"])  # a harmless key set later is not blamed
    with pytest.raises(ConfigError, match=r"^net\.hidden = 100000000 \(.*big\.toml\), net\.enc_blocks = 300000000 "
                                          r"\(override 'net\.enc_blocks=300000000'\) makes"):
        load_config(cfg, ["net.enc_blocks=300000000"])  # either alone is too large: both are named
    load_config(None, ["net.hidden=2048"])  # large, still within the bound


@pytest.mark.parametrize("change,named", [
    (lambda h: h["parts"]["generator"].update(hidden=2**20), "part 'generator': hidden 1048576, enc_blocks 1"),
    (lambda h: h["parts"]["generator"].update(hidden=1, enc_blocks=10**9), "enc_blocks 1000000000"),
    (lambda h: h["parts"]["generator"].update(n_controls=10**12), "n_controls 1000000000000"),
    (lambda h: h["parts"]["generator"]["generator"].update(style_to_output=True, style_combos=True) or
     h["parts"]["generator"].update(axis_sizes=[1000] * 8), "axis_sizes [1000, 1000, 1000"),
])
def test_a_checkpoint_header_with_a_hostile_size_is_one_line(tmp_path, capsys, change, named):
    bad = _rewrite_header(make_checkpoint(tmp_path / "g.safetensors"), tmp_path / "bad.safetensors", change)
    with pytest.raises(FormatError, match="makes a network of .* parameters"):
        load_checkpoint(bad)
    for argv in (["info", str(bad)], ["export-onnx", str(bad), "-o", str(tmp_path / "m.onnx")]):
        assert main(argv) == 1
        line = one_line_error(capsys, argv[0])
        assert f"{bad}: checkpoint part" in line and named in line and "more than the 2.68e+08 facts builds" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.safetensors", "g.safetensors"]


# -- checkpoint header fields of the wrong type or range ---------------------------------------------------------

_MISSING = object()


@pytest.mark.parametrize("where,value,message", [
    ("step", "x", "field 'step' must be a whole number at least 0, got \"x\""),
    ("step", -1, "field 'step' must be a whole number at least 0, got -1"),
    ("parts", 5, "field 'parts' must be an object, got 5"),
    ("data.fps", 0, "field 'data.fps' must be a number above 0 and at most 1000, got 0"),
    ("data.std", [1.0], "field 'data.std' holds 1 values for 52 controls"),
    ("data.controls", _MISSING, "field 'data.controls' is missing"),
    ("parts.generator.hidden", "wide", "field 'parts.generator.hidden' must be a whole number at least 1"),
    ("parts.generator.generator.source_pool", "take", "field 'parts.generator.generator.source_pool' must be one of"),
    ("metrics", {"score": "good"}, "field 'metrics.score' must be a number, got \"good\""),
    ("kind", "critic", "field 'kind' must be one of viseme, style, stargan"),
])
def test_a_checkpoint_header_field_of_the_wrong_kind_is_one_line(tmp_path, capsys, where, value, message):
    def change(header: dict) -> None:
        *path, key = where.split(".")
        for k in path:
            header = header[k]
        if value is _MISSING:
            del header[key]
        else:
            header[key] = value

    bad = _rewrite_header(make_checkpoint(tmp_path / "g.safetensors"), tmp_path / "bad.safetensors", change)
    with pytest.raises(FormatError, match="bad.safetensors: the checkpoint header"):
        load_checkpoint(bad)
    for argv in (["info", str(bad)], ["export-onnx", str(bad), "-o", str(tmp_path / "m.onnx")]):
        assert main(argv) == 1
        assert f"{bad}: the checkpoint header {message}" in one_line_error(capsys, argv[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.safetensors", "g.safetensors"]


def test_non_finite_metrics_still_load(tmp_path):
    ckpt = _rewrite_header(make_checkpoint(tmp_path / "g.safetensors"), tmp_path / "nan.safetensors",
                     lambda h: h["metrics"].update(score=float("nan")))
    assert np.isnan(load_checkpoint(ckpt).metrics["score"])


# -- normalisation statistics that make a control non-finite -----------------------------------------------------

def _zero_std_store(src: Path, out: Path) -> Path:
    """A copy of store ``src`` whose control 1 is constant with a std of 0 (written consistently:
    its hashes and fingerprint match, as a hand-made store's would)."""
    out.mkdir()
    meta = json.loads((src / "meta.json").read_text())
    frames = np.load(src / FRAMES)
    frames[:, 1] = 0.25
    np.save(out / FRAMES, frames)
    for name in ("visemes.npy",):
        (out / name).write_bytes((src / name).read_bytes())
    meta["normalisation"]["mean"][1], meta["normalisation"]["std"][1] = 0.25, 0.0
    takes = TakeTable.from_json(json.loads((src / TAKES).read_text()), len(meta["style_axes"]))
    windows = {s: np.load(src / windows_file(s)) for s in ("train", "val", "test")}
    for key in ("schema", "version", "files", "fingerprint"):
        meta.pop(key)
    write_store(out, meta, takes, windows)
    return out


def test_a_zero_std_is_named_not_reported_as_a_learning_rate(ds, tmp_path, capsys):
    bad = _zero_std_store(ds, tmp_path / "bad")
    open_dataset(bad)  # a consistent store: only its statistics are wrong
    run = tmp_path / "r"
    assert main(train_argv(bad, run, "steps=3", "log.every=1")) == 1
    line = one_line_error(capsys, "train")
    assert f"{bad / 'meta.json'}: the normalisation of control 'mouthClose' (mean 0.25, std 0)" in line
    assert "optim.lr" not in line and not run.exists()


# -- a resume state that is a pickle ------------------------------------------------------------------------------

class _Payload:
    """Unpickling this runs a shell command: the test checks it never runs."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("writer,message", [
    (lambda obj, path: torch.save(obj, path), "it holds Python objects, not only tensors and numbers"),
    (lambda obj, path: path.write_bytes(pickle.dumps(obj)), "not the zip archive torch.save writes"),
])
def test_a_pickled_resume_state_is_one_line_and_never_unpickled(ds, tmp_path, capsys, writer, message):
    run = tmp_path / "r"
    assert main(train_argv(ds, run, "steps=2", "ckpt.every=2")) == 0
    capsys.readouterr()
    state = RunDir(run).state_path_for(RunDir(run).latest())
    marker = tmp_path / "ran"
    writer({"schema": "facts.train_state", "version": 1, "step": _Payload(marker)}, state)
    before = state.read_bytes()
    assert main(train_argv(ds, run, "--resume", "steps=4")) == 1
    line = one_line_error(capsys, "train")
    assert line.startswith(f"facts train: error: {state}: not a facts resume-state file")
    assert message in line and "weights_only" not in line
    assert not marker.exists() and state.read_bytes() == before
    assert RunDir(run).steps() == [2] and hidden(run) == []


# -- SIGTERM saves as Ctrl-C does --------------------------------------------------------------------------------

def _tensors(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path).tensors


def test_sigterm_saves_a_checkpoint_and_the_run_resumes_to_the_same_tensors(ds, tmp_path, capsys):
    # A constant learning rate (decay_start=1): the run's length does not change its schedule,
    # so the terminated run may be asked for more steps than it will make.
    common = ["optim.decay_start=1.0", "ckpt.every=0", "log.every=1"]
    run = tmp_path / "t"
    p = subprocess.Popen([sys.executable, "-m", "facts", *train_argv(ds, run, *common, "steps=100000")],
                         env={**os.environ, "FACTS_NO_PROGRESS": "1"}, stderr=subprocess.PIPE, text=True)
    metrics = run / "metrics.jsonl"
    deadline = time.monotonic() + 120
    while not (metrics.is_file() and len(metrics.read_text().splitlines()) >= 3):
        assert p.poll() is None and time.monotonic() < deadline, p.stderr.read() if p.poll() is not None else "slow"
        time.sleep(0.05)
    p.send_signal(signal.SIGTERM)
    err = p.communicate(timeout=60)[1]
    assert p.returncode == 128 + signal.SIGTERM, err
    (saved,) = RunDir(run).steps()  # the only checkpoint: ckpt.every=0
    assert f"stopped by SIGTERM at step {saved}; saved " in err
    assert err.rstrip().endswith("facts train: stopped by SIGTERM")
    assert hidden(run) == []
    total = saved + 5
    assert main(train_argv(ds, run, "--resume", f"steps={total}")) == 0
    assert main(train_argv(ds, tmp_path / "straight", *common, f"steps={total}")) == 0
    a, b = _tensors(run / "final.safetensors"), _tensors(tmp_path / "straight" / "final.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


class _TermAt(VisemeTrainer):
    """Sends itself SIGTERM during step 2 (0-based)."""

    def train_step(self, step):
        out = super().train_step(step)
        if step == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return out


def test_sigterm_in_the_library_finishes_the_step_and_raises_interrupted(ds, tmp_path):
    cfg = load_config(None, TINY + ["steps=10", "ckpt.every=100", "val.every=100"])
    before = signal.getsignal(signal.SIGTERM)
    with single_thread(), pytest.raises(Interrupted) as e:
        _TermAt(cfg, open_dataset(ds), tmp_path / "r", CPU).fit()
    assert e.value.signum == signal.SIGTERM and isinstance(e.value, KeyboardInterrupt)
    assert RunDir(tmp_path / "r").steps() == [3]
    assert signal.getsignal(signal.SIGTERM) is before  # the handler is put back


class _KilledAt(VisemeTrainer):
    """Dies (as a kill -9 would: nothing runs after) in step 3, before its first checkpoint."""

    def train_step(self, step):
        if step == 3:
            raise SystemExit("killed")
        return super().train_step(step)


def test_a_fresh_start_drops_the_rows_of_a_run_killed_before_its_first_checkpoint(ds, tmp_path):
    cfg = load_config(None, TINY + ["steps=6", "ckpt.every=5", "log.every=1", "val.every=0"])
    store, run = open_dataset(ds), tmp_path / "r"
    with single_thread():
        with pytest.raises(SystemExit):
            _KilledAt(cfg, store, run, CPU).fit()
        assert RunDir(run).latest() is None and (run / "metrics.jsonl").read_text().count('"train"') == 3
        VisemeTrainer(cfg, store, run, CPU).fit()
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if r["phase"] == "train"] == [1, 2, 3, 4, 5, 6]


# -- one writer per run folder, through the library too --------------------------------------------------------------

def test_the_library_trainer_takes_the_run_folder_lock(ds, tmp_path):
    store = open_dataset(ds)
    cfg = load_config(None, TINY + ["steps=2", "ckpt.every=2", "val.every=0"])
    run = tmp_path / "r"
    holder = _holder(run)
    try:
        with single_thread():
            trainer = VisemeTrainer(cfg, store, run, CPU)
            for method in (trainer.fit, trainer.resume):
                with pytest.raises(FactsError, match=f"{run}: another facts process \\(process {holder.pid}\\) is "
                                                     "writing this training run now"):
                    method()
        assert sorted(os.listdir(run)) == [LOCK_NAME]
    finally:
        holder.kill()
        holder.wait()
    with single_thread(), folder_lock(run, "training run"):  # a caller's lock: the trainer holds it, once
        VisemeTrainer(cfg, store, run, CPU).fit()
        again = VisemeTrainer(load_config(None, TINY + ["steps=4", "val.every=0"]), store, run, CPU)
        again.resume()
        again.fit()
    assert load_checkpoint(run / "final.safetensors").step == 4 and hidden(run) == []


# -- a data-parallel rank that fails ----------------------------------------------------------------------------------

def test_a_rank_killed_mid_training_stops_the_other_with_one_line(ds, tmp_path):
    run = tmp_path / "r"
    argv = ["train", "viseme", "--data", str(ds), "--run", str(run), *SETTINGS, "steps=100000"]
    procs = start_ranks([argv, argv])
    metrics = run / "metrics.jsonl"
    deadline = time.monotonic() + 120
    while not (metrics.is_file() and len(metrics.read_text().splitlines()) >= 3):
        assert all(p.poll() is None for p in procs) and time.monotonic() < deadline
        time.sleep(0.05)
    procs[1].kill()  # kill -9: the OOM killer, a lost node
    (code, err), (killed, _) = finish(procs, timeout=60)
    assert killed == -signal.SIGKILL and code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"facts train: error: {run}: step "), err
    assert "another of the 2 training processes stopped, so this one stops too (the last checkpoint is" in lines[0]
    assert hidden(run) == [] and RunDir(run).steps()


def test_a_rank_that_refuses_its_data_stops_the_other_with_one_line(ds, tmp_path):
    bad = _zero_std_store(ds, tmp_path / "bad")
    run = tmp_path / "r"
    argv = ["train", "viseme", "--run", str(run), *SETTINGS, "steps=100"]
    (code0, err0), (code1, err1) = finish(start_ranks([argv + ["--data", str(ds)], argv + ["--data", str(bad)]]),
                                          timeout=60)
    assert (code0, code1) == (1, 1)
    assert err1.strip().splitlines() == [err1.strip()] and "the normalisation of control 'mouthClose'" in err1
    assert err0.strip().splitlines() == [err0.strip()]
    assert f"{run}: step 0: another of the 2 training processes stopped" in err0 and "no checkpoint was written" in err0
    assert not run.exists()
