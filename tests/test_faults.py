"""The fault and hostile-input sweep: every case fails with one clear line, or works.

Grouped by kind: 1 ``--force``, 2 take ids as paths, 3 ``best`` after a
resume, 4 unwritable outputs and full disks, 5 damaged datasets and diverging losses,
6 concurrent writers, 7 ``.npz`` decompression bounds, 8 object and malformed ``.npz``
members (pickle is never loaded), 9 damaged checkpoints, 10 stale temporaries, then the
smaller ones. Faults of the file system are simulated by patching ``os`` functions (tests run
as root, which permissions do not stop); "kill -9" is an exception nothing catches.
"""

from __future__ import annotations

import errno
import io
import json
import os
import pickle
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_dataset_corpus import standard_takes, write_corpus
from test_train_trainer import CPU, TINY, single_thread, write_synthetic_store

from facts.cli import main
from facts.datasets.build import BuildOptions, build_dataset
from facts.datasets.store import FRAMES, open_dataset
from facts.devkit.tiny_models import make_checkpoint
from facts.export.backends import Generator, open_generator
from facts.export.onnx_export import claim_versioned_path
from facts.phonemes.aligned import read_aligned
from facts.phonemes.sources.align_job import inputs_from_row
from facts.phonemes.textgrid import read_textgrid
from facts.toolkit import atomic, limits
from facts.toolkit.atomic import atomic_dir, atomic_file, reserve_name
from facts.toolkit.clip import Clip
from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.formats import read_clip, write_clip
from facts.toolkit.manifest import (
    ManifestRow,
    output_path,
    read_manifest,
    write_manifest,
)
from facts.train.checkpoint import load_checkpoint, read_header, save_checkpoint
from facts.train.config import load_config
from facts.train.networks import NetSpec, build_network
from facts.train.run_dir import RunDir, save_state
from facts.train.train_viseme import VisemeTrainer

OPTS = BuildOptions(rig="arkit", val=0.25, seed=3)
NAMES = ("jawOpen", "mouthClose", "browInnerUp")


def one_line_error(capsys, command: str) -> str:
    """The CLI's stderr, checked to be exactly one ``facts COMMAND: error:`` line."""
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if not line.startswith("facts: note:") and ": warning: " not in line]
    assert len(lines) == 1 and lines[0].startswith(f"facts {command}: error: "), err
    return lines[0]


def hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def dead_pid() -> int:
    """The id of a process that has just exited."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def small_clip(frames: int = 20) -> Clip:
    return Clip(np.linspace(0, 1, frames * 3, dtype=np.float32).reshape(frames, 3), NAMES, 60.0)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    return write_corpus(tmp_path_factory.mktemp("corpus") / "c", standard_takes(2))


# -- 1. build-dataset --force only replaces a dataset --------------------------------------------

def test_force_refuses_to_replace_the_input_corpus(corpus, tmp_path, capsys):
    c2 = tmp_path / "c2"
    shutil.copytree(corpus.parent, c2)
    before = sorted(p.name for p in c2.iterdir())
    assert main(["build-dataset", str(c2 / "manifest.csv"), "-o", str(c2), "--force", "--rig", "arkit"]) == 1
    assert "is not a facts dataset" in one_line_error(capsys, "build-dataset")
    assert sorted(p.name for p in c2.iterdir()) == before and hidden(c2) == []


def test_force_replaces_a_dataset(corpus, tmp_path):
    build_dataset(corpus, tmp_path / "ds", OPTS)
    other = BuildOptions(rig="arkit", val=0.25, seed=3, window=20)
    assert build_dataset(corpus, tmp_path / "ds", other, force=True).meta["window"] == 20
    assert hidden(tmp_path) == []


def test_force_never_replaces_a_file(corpus, tmp_path):
    (tmp_path / "ds").write_text("precious")
    with pytest.raises(FactsError, match="is a file, not a folder"):
        build_dataset(corpus, tmp_path / "ds", OPTS, force=True)
    assert (tmp_path / "ds").read_text() == "precious"


# -- 2. take ids are plain names -------------------------------------------------------------------

BAD_IDS = ["../takes/x", "/etc/x", "a/b", "a\\b", "..", ".", ".hidden", "a\x00b", "a\tb", "C:x"]


@pytest.mark.parametrize("take", BAD_IDS)
def test_manifest_refuses_take_ids_that_are_paths(tmp_path, take):
    m = tmp_path / "m.jsonl"
    m.write_text(json.dumps({"take": "ok", "animation": "a.npz"}) + "\n"
                 + json.dumps({"take": take, "animation": "a.npz"}) + "\n")
    with pytest.raises(FormatError) as e:
        read_manifest(m)
    assert e.value.line == 2 and e.value.column == "take"


@settings(max_examples=150, deadline=None)
@given(st.text(min_size=1, max_size=12))
def test_any_accepted_take_id_stays_inside_the_output_folder(tmp_path_factory, take):
    out = tmp_path_factory.getbasetemp() / "out"
    try:
        path = output_path(out, take, ".csv")
    except FactsError:
        return
    assert path.resolve().parent == out.resolve()


def test_transfer_batch_cannot_write_outside_its_folder(tmp_path, samples, capsys):
    ckpt = make_checkpoint(tmp_path / "g.safetensors")
    inputs = tmp_path / "takes"
    inputs.mkdir()
    victim = inputs / "x.csv"
    shutil.copy(samples / "livelinkface" / "S07-001.csv", victim)
    before = victim.read_bytes()
    m = tmp_path / "m.csv"
    m.write_text("take,animation\n../takes/x,takes/x.csv\n")
    assert main(["transfer", str(m), "--model", str(ckpt), "--backend", "torch", "--style", "emotion=happy",
                 "-o", str(tmp_path / "out")]) == 1
    assert "path separator" in one_line_error(capsys, "transfer")
    assert victim.read_bytes() == before


def test_align_batch_output_is_checked_too(tmp_path):
    row = ManifestRow(line=2, take="../../x", animation=tmp_path / "a.csv")
    with pytest.raises(FactsError, match="path separator"):
        inputs_from_row(row, None, tmp_path / "out")


# -- 3. best.safetensors after kill -9 and --resume ------------------------------------------------

class _Killed(Exception):
    """Stands for kill -9: nothing catches it, nothing is saved on the way out."""


def _viseme_run(store, run: Path, kill_at: int | None = None, resume: bool = False) -> None:
    # "min" frame accuracy: the first validation (step 20) stays the best, so a step-30
    # checkpoint copied to best after the resume would show.
    cfg = load_config(None, TINY + ["steps=40", "ckpt.every=10", "val.every=20", "ckpt.keep_last=10",
                                    "ckpt.best_metric=frame_acc", "ckpt.best_mode=min"])
    with single_thread():
        trainer = VisemeTrainer(cfg, store, run, CPU)
        if resume:
            trainer.resume()
        if kill_at is not None:
            step = trainer.train_step

            def dying(i):
                if i == kill_at:
                    raise _Killed
                return step(i)
            trainer.train_step = dying
        trainer.fit()


def test_best_after_kill_and_resume_is_the_uninterrupted_runs_best(tmp_path):
    store = open_dataset(write_synthetic_store(tmp_path / "ds", n_takes=8, frames=90))
    _viseme_run(store, tmp_path / "a")
    with pytest.raises(_Killed):
        _viseme_run(store, tmp_path / "b", kill_at=25)  # killed between step 20 and 30
    assert RunDir(tmp_path / "b").steps() == [10, 20]
    _viseme_run(store, tmp_path / "b", resume=True)
    a, b = load_checkpoint(tmp_path / "a" / "best.safetensors"), load_checkpoint(tmp_path / "b" / "best.safetensors")
    assert a.step == 20 and b.step == 20
    assert b.metrics == a.metrics
    assert all(torch.equal(a.tensors[k], b.tensors[k]) for k in a.tensors)


# -- 4. unwritable outputs, full disks ----------------------------------------------------------------

def _no_space(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def _denied(src, dst, *args, **kwargs):
    raise PermissionError(errno.EACCES, "Permission denied", str(src))


WRITERS = {
    "clip npz": lambda d: write_clip(small_clip(), d / "o.npz"),
    "clip csv": lambda d: write_clip(small_clip(), d / "o.csv"),
    "manifest": lambda d: write_manifest(d / "o.csv", [{"take": "t", "animation": "t.npz"}]),
    "checkpoint": lambda d: make_checkpoint(d / "o.safetensors"),
    "resume state": lambda d: save_state(d / "o.state.pt", {"step": 1}),
    "dataset": lambda d: build_dataset(d.parent / "corpus" / "manifest.csv", d / "o", OPTS),
}


@pytest.mark.parametrize("fault,reason", [(_no_space, "no space left"), (_denied, "permission denied")])
@pytest.mark.parametrize("writer", sorted(WRITERS))
def test_a_failing_disk_is_one_line_naming_the_output(tmp_path, monkeypatch, writer, fault, reason):
    if writer == "dataset":
        write_corpus(tmp_path / "corpus", standard_takes(1))
    out = tmp_path / "out"
    out.mkdir()
    monkeypatch.setattr(atomic.os, "replace", fault)
    monkeypatch.setattr(atomic.os, "rename", fault)
    with pytest.raises(FactsError) as e:
        WRITERS[writer](out)
    message = str(e.value)
    assert message.startswith(str(out / "o")) and reason in message and ".tmp-" not in message
    assert "\n" not in message and os.listdir(out) == []


def test_a_write_that_runs_out_of_space_midway(tmp_path, monkeypatch):
    monkeypatch.setattr(Path, "write_bytes", _no_space)
    with pytest.raises(FactsError, match=r"o\.safetensors: cannot write it \(no space left"):
        make_checkpoint(tmp_path / "o.safetensors")
    assert os.listdir(tmp_path) == []


def test_a_dataset_write_that_runs_out_of_space_midway(tmp_path, monkeypatch):
    from facts.datasets import store

    write_corpus(tmp_path / "corpus", standard_takes(1))

    def full(path, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))
    monkeypatch.setattr(store.np, "save", full)
    with pytest.raises(FactsError, match=r"ds: cannot write it \(no space left on the device\)$"):
        build_dataset(tmp_path / "corpus" / "manifest.csv", tmp_path / "ds", OPTS)
    assert hidden(tmp_path) == [] and not (tmp_path / "ds").exists()


def test_cli_output_under_a_file_and_on_a_full_disk(tmp_path, samples, monkeypatch, capsys):
    src = str(samples / "livelinkface" / "S07-001.csv")
    (tmp_path / "f").write_text("")
    assert main(["convert", src, str(tmp_path / "f" / "o.npz")]) == 1
    assert "a file stands where a folder" in one_line_error(capsys, "convert")
    monkeypatch.setattr(atomic.os, "replace", _no_space)
    assert main(["convert", src, str(tmp_path / "o.npz")]) == 1
    assert f"{tmp_path / 'o.npz'}: cannot write it (no space left" in one_line_error(capsys, "convert")
    assert sorted(os.listdir(tmp_path)) == ["f"]


def test_evaluate_into_an_existing_file(tmp_path, capsys):
    (tmp_path / "r").write_text("")
    assert main(["evaluate", str(tmp_path / "g.safetensors"), str(tmp_path), "-o", str(tmp_path / "r")]) == 1
    assert "is a file; -o names the report folder" in one_line_error(capsys, "evaluate")


# -- 5. damaged datasets, diverging losses --------------------------------------------------------------

@pytest.fixture
def nan_store(tmp_path) -> Path:
    ds = write_synthetic_store(tmp_path / "ds", n_takes=6, frames=60)
    frames = np.load(ds / FRAMES, mmap_mode="r+")
    frames[37, 2] = np.nan
    frames.flush()
    return ds


def test_training_refuses_a_store_whose_hash_differs(nan_store, tmp_path, capsys):
    assert main(["train", "viseme", "--data", str(nan_store), "--run", str(tmp_path / "r"), "steps=2"]) == 1
    assert "frames.npy: damaged dataset: its content hash differs" in one_line_error(capsys, "train")
    assert not (tmp_path / "r" / "checkpoints").exists()


def test_a_store_with_non_finite_values_is_refused(nan_store):
    from facts.toolkit.hashing import file_sha256

    meta = json.loads((nan_store / "meta.json").read_text())
    meta["files"][FRAMES] = file_sha256(nan_store / FRAMES)  # hashes match: the values are still bad
    (nan_store / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(FormatError, match="frame 37: damaged dataset: a value is not finite"):
        open_dataset(nan_store)


def test_a_non_finite_loss_stops_training_and_keeps_the_last_good_checkpoint(tmp_path):
    store = open_dataset(write_synthetic_store(tmp_path / "ds", n_takes=6, frames=60))
    cfg = load_config(None, TINY + ["steps=30", "ckpt.every=5", "log.every=5", "val.every=0"])
    with single_thread():
        trainer = VisemeTrainer(cfg, store, tmp_path / "r", CPU)
        step = trainer.train_step

        def diverging(i):
            metrics = step(i)
            if i >= 7:
                for p in trainer.nets["viseme"].parameters():
                    p.data.fill_(float("nan"))
                metrics = {k: torch.tensor(float("nan")) for k in metrics}
            return metrics
        trainer.train_step = diverging
        with pytest.raises(FactsError, match="step 10: training loss .* became nan; training stopped") as e:
            trainer.fit()
    run = RunDir(tmp_path / "r")
    assert run.steps() == [5] and "step-00000005.safetensors" in str(e.value)
    load_checkpoint(run.latest())  # the kept checkpoint is good


def test_non_finite_weights_are_never_saved(tmp_path):
    store = open_dataset(write_synthetic_store(tmp_path / "ds", n_takes=6, frames=60))
    cfg = load_config(None, TINY + ["steps=30", "ckpt.every=5", "log.every=100", "val.every=0"])
    with single_thread():
        trainer = VisemeTrainer(cfg, store, tmp_path / "r", CPU)
        step = trainer.train_step

        def poisoned(i):
            if i == 7:
                next(trainer.nets["viseme"].parameters()).data[0] = float("inf")
            return step(i)
        trainer.train_step = poisoned
        with pytest.raises(FactsError, match="step 10: weight viseme.* became non-finite"):
            trainer.fit()
    assert RunDir(tmp_path / "r").steps() == [5]


# -- 6. concurrent writers --------------------------------------------------------------------------------

def test_concurrent_exports_get_different_versions(tmp_path):
    with (claim_versioned_path(tmp_path / "m.onnx", False) as (first, n1),
          claim_versioned_path(tmp_path / "m.onnx", False) as (second, n2)):
        assert (first.name, n1, second.name, n2) == ("m.v1.onnx", 1, "m.v2.onnx", 2)
    assert hidden(tmp_path) == []


def test_a_reservation_of_a_live_process_is_respected_and_a_dead_ones_removed(tmp_path, capsys):
    (tmp_path / ".m.v1.onnx.reserved").write_text(str(os.getppid()))
    with claim_versioned_path(tmp_path / "m.onnx", False) as (path, _):
        assert path.name == "m.v2.onnx"
    (tmp_path / ".m.v1.onnx.reserved").write_text(str(dead_pid()))
    with claim_versioned_path(tmp_path / "m.onnx", False) as (path, _):
        assert path.name == "m.v1.onnx"
    assert "left by an interrupted run" in capsys.readouterr().err
    with reserve_name(tmp_path / "x.onnx") as ok, reserve_name(tmp_path / "x.onnx") as again:
        assert ok and not again


def test_a_dataset_folder_that_appears_meanwhile_is_not_replaced(tmp_path):
    with pytest.raises(FactsError, match="appeared while this was being written"), atomic_dir(tmp_path / "ds") as tmp:
        (tmp / "meta.json").write_text("{}")
        (tmp_path / "ds").mkdir()
        (tmp_path / "ds" / "theirs").write_text("other build")
    assert os.listdir(tmp_path / "ds") == ["theirs"] and hidden(tmp_path) == []


def test_a_build_racing_another_does_not_replace_it(corpus, tmp_path, monkeypatch):
    from facts.datasets import build

    real = build.write_store

    def racing(directory, *args):
        meta = real(directory, *args)
        shutil.copytree(directory, tmp_path / "ds")  # the other build finished first
        return meta
    monkeypatch.setattr(build, "write_store", racing)
    with pytest.raises(FactsError, match="appeared while"):
        build_dataset(corpus, tmp_path / "ds", OPTS)
    open_dataset(tmp_path / "ds")


# -- 7. .npz decompression bounds, absurd frame rates ---------------------------------------------------------

def _npz(path: Path, members: dict[str, bytes], compress: bool = False) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as z:
        for name, data in members.items():
            z.writestr(name + ".npy", data)
    return path


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=True)
    return buf.getvalue()


def _header_only(shape: tuple[int, ...], dtype: str = "<f4") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buf.getvalue() + b"\0" * 64


def _clip_members(**override: bytes) -> dict[str, bytes]:
    members = {
        "schema": _npy(np.array("facts.clip")), "version": _npy(np.array(1)),
        "values": _npy(np.zeros((4, 3), np.float32)), "names": _npy(np.array(NAMES)),
        "fps": _npy(np.array(60.0)), "start_timecode": _npy(np.array("")),
        "has_start_timecode": _npy(np.array(False)),
    }
    members.update(override)
    return members


def test_a_huge_declared_shape_is_refused_before_loading(tmp_path, capsys):
    p = _npz(tmp_path / "bomb.npz", _clip_members(values=_header_only((10**9, 1000))))
    with pytest.raises(FormatError, match=r"member 'values' declares shape \[1000000000, 1000\]"):
        read_clip(p)
    assert main(["info", str(p)]) == 1 and "declares shape" in one_line_error(capsys, "info")


def test_a_member_that_inflates_past_the_limit_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(limits, "MAX_NPZ_BYTES", 1 << 20)
    big = _clip_members(values=_npy(np.zeros((100_000, 3), np.float32)))  # 1.2 MB, a few kB zipped
    p = _npz(tmp_path / "bomb.npz", big, compress=True)
    assert p.stat().st_size < 20_000
    with pytest.raises(FormatError, match="member 'values' declares 1200128 bytes, over the 1048576-byte limit"):
        read_clip(p)
    assert main(["convert", str(p), str(tmp_path / "o.csv")]) == 1
    assert "over the" in one_line_error(capsys, "convert") and not (tmp_path / "o.csv").exists()
    many = _clip_members(values=_npy(np.zeros((60_000, 3), np.float32)), names=_npy(np.zeros(150_000, np.float32)))
    with pytest.raises(FormatError, match="declare over 1048576 bytes in all"):
        read_clip(_npz(tmp_path / "many.npz", many, compress=True))


@pytest.mark.parametrize("fps", ["1e7", "0", "-5", "nan", "inf"])
def test_absurd_frame_rates_are_refused(tmp_path, samples, capsys, fps):
    src = str(samples / "livelinkface" / "S07-001.csv")
    assert main(["convert", src, str(tmp_path / "o.npz"), "--fps", fps]) == 1
    assert "--fps must be a frame rate above 0 and at most 1000" in one_line_error(capsys, "convert")
    with pytest.raises(FactsError, match="--fps must be a frame rate"):
        BuildOptions(fps=float(fps)).check()


# -- 8. object-dtype and malformed members; pickle is never loaded ---------------------------------------------

class _Payload:
    """Unpickling this creates a file: proof that pickle ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_a_pickle_payload_is_refused_and_never_runs(tmp_path, capsys):
    marker = tmp_path / "pwned"
    payload = _npy(np.array([_Payload(marker)], dtype=object))
    assert pickle.loads(pickle.dumps(_Payload(tmp_path / "check"))) is None and (tmp_path / "check").exists()
    clip = _npz(tmp_path / "c.npz", _clip_members(names=payload))
    aligned = _npz(tmp_path / "a.npz", {"schema": _npy(np.array("facts.aligned")), "version": _npy(np.array(1)),
                                        "tokens": payload})
    for read, path in ((read_clip, clip), (read_aligned, aligned)):
        with pytest.raises(FormatError, match="holds Python objects, which only pickle could load"):
            read(path)
    for argv in (["info", str(clip)], ["convert", str(clip), str(tmp_path / "o.csv")], ["info", str(aligned)]):
        assert main(argv) == 1
        assert "holds Python objects" in one_line_error(capsys, argv[0])
    assert not marker.exists()


def test_object_members_in_build_dataset_name_the_take(tmp_path, capsys):
    m = write_corpus(tmp_path / "c", standard_takes(1))
    _npz(m.parent / "happy-a1-0.npz", _clip_members(values=_npy(np.array([None], dtype=object))))
    assert main(["build-dataset", str(m), "-o", str(tmp_path / "ds"), "--rig", "arkit"]) == 1
    line = one_line_error(capsys, "build-dataset")
    assert "take 'happy-a1-0'" in line and "member 'values' holds Python objects" in line


@pytest.mark.parametrize("member,value,match", [
    ("fps", np.array("sixty"), "member 'fps' is malformed"),
    ("fps", np.array([60.0, 30.0]), "member 'fps' is malformed"),
    ("version", np.array("one"), "malformed schema or version"),
    ("values", np.zeros((4, 3), np.float64), "values must be float32"),
])
def test_a_member_of_the_wrong_kind_is_one_line_naming_it(tmp_path, member, value, match):
    p = _npz(tmp_path / "c.npz", _clip_members(**{member: _npy(value)}))
    with pytest.raises(FormatError, match=match):
        read_clip(p)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_damaged_clip_files_fail_cleanly(tmp_path, data):
    good = _npz(tmp_path / "good.npz", _clip_members()).read_bytes()
    raw = bytearray(good)
    for _ in range(data.draw(st.integers(1, 6))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw)))
    p = tmp_path / "bad.npz"
    p.write_bytes(bytes(raw[:cut]))
    try:
        read_clip(p)
    except FactsError:
        pass


# -- 9. damaged checkpoints ------------------------------------------------------------------------------------

def test_a_flipped_byte_in_a_tensor_is_a_damaged_checkpoint(tmp_path, capsys):
    ckpt = make_checkpoint(tmp_path / "g.safetensors")
    raw = bytearray(ckpt.read_bytes())
    raw[-3] ^= 0x40  # an exponent bit of the last weight
    ckpt.write_bytes(bytes(raw))
    read_header(ckpt)  # the header itself is intact
    with pytest.raises(FormatError, match="damaged checkpoint: its weights differ from the content hash"):
        load_checkpoint(ckpt)
    for argv in (["info", str(ckpt)], ["export-onnx", str(ckpt), "-o", str(tmp_path / "m.onnx")]):
        assert main(argv) == 1 and "damaged checkpoint" in one_line_error(capsys, argv[0])
    assert not list(tmp_path.glob("*.onnx"))


def test_nan_weights_are_a_damaged_model_not_a_bad_take(tmp_path, samples, capsys):
    info = read_header(make_checkpoint(tmp_path / "ok.safetensors"))
    spec = NetSpec.from_json(info["parts"]["generator"])
    net = build_network(spec)
    with torch.no_grad():
        next(net.parameters())[0] = float("nan")
    from facts.devkit.tiny_models import data_info

    bad = save_checkpoint(tmp_path / "nan.safetensors", "stargan", {"generator": net}, data_info(), {}, step=1)
    src = str(samples / "livelinkface" / "S07-001.csv")
    assert main(["transfer", src, "--model", str(bad), "--backend", "torch", "--style", "emotion=happy",
                 "-o", str(tmp_path / "o.csv")]) == 1
    line = one_line_error(capsys, "transfer")
    assert "nan.safetensors" in line and "damaged model" in line and "S07-001" not in line


def test_non_finite_output_of_a_backend_is_refused():
    gen = Generator(Path("m.onnx"), "onnx", NAMES, "arkit", 60.0, [], lambda x, s: x * np.nan)
    with pytest.raises(FactsError, match="m.onnx: the model gives non-finite output"):
        gen.run(np.zeros((1, 4, 3)), np.zeros((1, 0)))


def test_checkpoints_without_a_content_hash_still_load(tmp_path):
    from safetensors import safe_open
    from safetensors.torch import save_file

    ckpt = make_checkpoint(tmp_path / "g.safetensors")
    header = read_header(ckpt)
    del header["tensors_sha256"]
    with safe_open(str(ckpt), framework="pt") as f:
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    save_file(tensors, str(tmp_path / "old.safetensors"), metadata={"facts": json.dumps(header)})
    assert load_checkpoint(tmp_path / "old.safetensors").step == 7
    open_generator(tmp_path / "old.safetensors", "torch")


# -- 10. stale temporaries -----------------------------------------------------------------------------------

def test_stale_temporaries_are_removed_when_the_output_is_next_written(corpus, tmp_path, capsys):
    gone, alive = dead_pid(), os.getppid()
    stale_file = tmp_path / f".o.npz.tmp-{gone}-0123abcd.npz"
    live_file = tmp_path / f".o.npz.tmp-{alive}-0123abcd.npz"
    stale_dir = tmp_path / f".ds.tmp-{gone}-89abcdef"
    for p in (stale_file, live_file):
        p.write_bytes(b"half")
    stale_dir.mkdir()
    (stale_dir / FRAMES).write_bytes(b"half")
    write_clip(small_clip(), tmp_path / "o.npz")
    build_dataset(corpus, tmp_path / "ds", OPTS)
    err = capsys.readouterr().err
    assert not stale_file.exists() and not stale_dir.exists() and live_file.exists()
    assert f"removed {stale_file}" in err and f"removed {stale_dir}" in err and f"process {gone} is gone" in err


def test_a_failed_write_leaves_no_temporary(tmp_path):
    with pytest.raises(RuntimeError), atomic_file(tmp_path / "o.npz") as tmp:
        tmp.write_bytes(b"x")
        raise RuntimeError("interrupted")
    assert os.listdir(tmp_path) == []


# -- smaller ones ------------------------------------------------------------------------------------------------

def test_garbage_textgrid_is_not_called_empty(tmp_path):
    p = tmp_path / "g.TextGrid"
    p.write_text("\n\nhello there, this is not praat\n")
    with pytest.raises(FormatError, match="line 3: not a TextGrid: no 'File type") as e:
        read_textgrid(p)
    assert "empty" not in str(e.value)
    p.write_text("  \n")
    with pytest.raises(FormatError, match="empty file"):
        read_textgrid(p)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.text(max_size=200))
def test_any_text_is_a_textgrid_or_a_format_error(tmp_path, text):
    p = tmp_path / "t.TextGrid"
    p.write_text(text, encoding="utf-8")
    try:
        read_textgrid(p)
    except FormatError:
        pass


def test_info_on_a_broken_safetensors_says_what_is_wrong(tmp_path, capsys):
    p = tmp_path / "x.safetensors"
    p.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{garbage")
    assert main(["info", str(p)]) == 1
    line = one_line_error(capsys, "info")
    assert "not a safetensors checkpoint" in line and "clip" not in line


def test_build_dataset_suggests_only_options_that_exist(tmp_path, capsys):
    d = tmp_path / "c"
    d.mkdir()
    (d / "t.csv").write_text("jawOpen,mouthClose\n0.1,0.2\n0.3,0.4\n")
    (d / "m.csv").write_text("take,animation,emotion\nt,t.csv,happy\nu,t.csv,sad\n")
    assert main(["build-dataset", str(d / "m.csv"), "-o", str(tmp_path / "ds")]) == 1
    line = one_line_error(capsys, "build-dataset")
    assert "facts convert --in-fps" in line and "(fps, --in-fps)" not in line


def test_step_best_and_final_checkpoints_share_one_mode(tmp_path):
    store = open_dataset(write_synthetic_store(tmp_path / "ds", n_takes=6, frames=60))
    cfg = load_config(None, TINY + ["steps=4", "ckpt.every=2", "val.every=2"])
    with single_thread():
        VisemeTrainer(cfg, store, tmp_path / "r", CPU).fit()
    run = RunDir(tmp_path / "r")
    files = [run.ckpt_path(2), run.state_path_for(run.ckpt_path(2)), run.best, run.final, run.config]
    umask = os.umask(0)
    os.umask(umask)
    assert {oct(p.stat().st_mode & 0o777) for p in files} == {oct(0o666 & ~umask)}
