"""Faults of outputs: nothing a command reads is ever overwritten, nothing but a regular file is
replaced, one writer at a time in a run or batch folder, files that belong together appear
together, and a replaced link leaves nothing behind.

Each refusal is one line naming the file, exit status 1, the inputs byte for byte as they were
and no temporaries left (:func:`test_faults.hidden`).
"""

from __future__ import annotations

import errno
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from test_dataset_corpus import standard_takes, write_corpus
from test_faults import hidden, one_line_error
from test_train_trainer import TINY, write_synthetic_store

from facts.cli import main
from facts.datasets.build import BuildOptions, build_dataset
from facts.datasets.store import open_dataset
from facts.devkit.tiny_models import make_checkpoint
from facts.toolkit import atomic
from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FactsError

TAKE = "livelinkface/S07-001.csv"
TEXTGRID = 'File type = "ooTextFile"\nObject class = "TextGrid"\n\nxmin = 0\nxmax = 1\ntiers? <absent>\n'


@pytest.fixture
def take(samples, tmp_path) -> Path:
    path = tmp_path / "take.csv"
    shutil.copy(samples / TAKE, path)
    return path


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("model") / "g.safetensors")


def transfer(model: Path, *args: str) -> list[str]:
    return ["transfer", *args, "--model", str(model), "--backend", "torch", "--style", "emotion=happy,actor=A"]


# -- an output that is an input ---------------------------------------------------------------------

def test_align_never_replaces_its_animation_or_textgrid(take, tmp_path, capsys):
    tg = tmp_path / "take.TextGrid"
    tg.write_text(TEXTGRID)
    before = take.read_bytes(), tg.read_bytes()
    for out in (take, tg):
        assert main(["align", str(take), "--textgrid", str(tg), "-o", str(out)]) == 1
        line = one_line_error(capsys, "align")
        assert f"{out}: is an input of this command" in line and "refusing to write over it" in line
    assert (take.read_bytes(), tg.read_bytes()) == before and hidden(tmp_path) == []


def test_convert_never_replaces_its_source_by_any_name(take, tmp_path, capsys, monkeypatch):
    before = take.read_bytes()
    os.link(take, tmp_path / "hard.csv")
    (tmp_path / "soft.csv").symlink_to(take)
    monkeypatch.chdir(tmp_path)
    for out in ("take.csv", "./take.csv", str(take), "hard.csv", "soft.csv"):
        assert main(["convert", str(take), out, "--fps", "60"]) == 1
        assert "is an input of this command (IN" in one_line_error(capsys, "convert")
    assert take.read_bytes() == before and hidden(tmp_path) == []


def test_transfer_of_one_take_never_replaces_it(take, model, tmp_path, capsys):
    before = take.read_bytes()
    assert main(transfer(model, str(take), "-o", str(take))) == 1
    assert "is an input of this command" in one_line_error(capsys, "transfer")
    assert take.read_bytes() == before


def test_a_batch_whose_output_is_another_rows_take_writes_nothing(samples, model, tmp_path, capsys):
    d = tmp_path / "d"
    d.mkdir()
    for name in ("a.csv", "b.csv"):
        shutil.copy(samples / TAKE, d / name)
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    (tmp_path / "m.csv").write_text("take,animation\nb,d/a.csv\nc,d/b.csv\n")  # b's output is d/b.csv: c's take
    assert main(transfer(model, str(tmp_path / "m.csv"), "-o", str(d))) == 1
    line = one_line_error(capsys, "transfer")
    assert f"{d / 'b.csv'}: is an input of this command" in line and "line 3" in line
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before
    assert main(transfer(model, str(d), "-o", str(d))) == 1  # a folder into itself
    assert "is an input of this command (a take of the folder" in one_line_error(capsys, "transfer")
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before


def test_a_writer_outside_the_cli_is_protected_too(take):
    from facts.toolkit.atomic import protect_inputs

    before = take.read_bytes()
    with protect_inputs({take: "the take"}), pytest.raises(FactsError, match="is an input of this command"):
        with atomic_file(take) as tmp:
            tmp.write_text("replaced")
    assert take.read_bytes() == before and hidden(take.parent) == []


# -- outputs that are not regular files ---------------------------------------------------------------

def _node(path: Path, kind: str) -> Path:
    try:
        if kind == "fifo":
            os.mkfifo(path)
        else:
            os.mknod(path, stat.S_IFCHR | 0o644, os.makedev(1, 3))  # what /dev/null is
    except PermissionError:
        pytest.skip("creating device nodes needs root")
    return path


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_a_device_or_fifo_output_is_never_replaced(take, model, tmp_path, capsys, kind):
    out = _node(tmp_path / "n.csv", kind)
    mode = out.stat().st_mode
    for argv, cmd in ((["convert", str(take), str(out)], "convert"),
                      (transfer(model, str(take), "-o", str(out)), "transfer")):
        assert main(argv) == 1
        line = one_line_error(capsys, cmd)
        assert f"{out}: is a " in line and "never replaces one of these" in line
    assert out.lstat().st_mode == mode and hidden(tmp_path) == []
    with pytest.raises(FactsError, match="never replaces"), atomic_file(out) as tmp:
        tmp.write_text("x")
    assert out.lstat().st_mode == mode


def test_dev_null_is_refused_as_an_output(take, capsys):
    assert main(["convert", str(take), os.devnull]) == 1
    assert "/dev/null: is a character device" in one_line_error(capsys, "convert")
    assert stat.S_ISCHR(os.stat(os.devnull).st_mode)


# -- one writer at a time -------------------------------------------------------------------------------

def _holder(folder: Path) -> subprocess.Popen:
    """Another process holding ``folder``'s lock until its stdin closes."""
    code = ("import sys; from facts.toolkit.folder_lock import folder_lock\n"
            f"with folder_lock({str(folder)!r}):\n    print('held', flush=True); sys.stdin.read()")
    p = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held", "facts.toolkit.folder_lock is missing"
    return p


def test_a_second_training_run_in_the_same_folder_is_refused(tmp_path, capsys):
    from facts.toolkit.folder_lock import LOCK_NAME

    ds = write_synthetic_store(tmp_path / "ds", n_takes=6, frames=60)
    run = tmp_path / "r"
    argv = ["train", "viseme", "--data", str(ds), "--run", str(run), *TINY, "steps=2", "val.every=0", "threads=1"]
    holder = _holder(run)
    try:
        assert main(argv) == 1
        line = one_line_error(capsys, "train")
        assert f"{run}: another facts process (process {holder.pid}) is writing this training run now" in line
        assert sorted(os.listdir(run)) == [LOCK_NAME]
    finally:
        holder.kill()  # as kill -9 would: the kernel releases its lock
        holder.wait()
    assert main(argv) == 0
    assert (run / "final.safetensors").is_file() and hidden(run) == []


def test_a_second_batch_into_the_same_folder_is_refused(samples, model, tmp_path, capsys):
    from facts.toolkit.folder_lock import LOCK_NAME, folder_lock

    src = tmp_path / "takes"
    src.mkdir()
    shutil.copy(samples / TAKE, src / "a.csv")
    out = tmp_path / "out"
    with folder_lock(out):
        assert main(transfer(model, str(src), "-o", str(out))) == 1
        assert "is writing this batch output folder now" in one_line_error(capsys, "transfer")
        assert os.listdir(out) == [LOCK_NAME]
    assert not out.exists()  # the lock made the folder; nothing was written into it
    assert main(transfer(model, str(src), "-o", str(out))) == 0
    assert os.listdir(out) == ["a.csv"]


def test_a_failed_batch_leaves_no_folder_it_made(model, tmp_path, capsys):
    (tmp_path / "m.csv").write_text("take,animation\nx,missing.csv\n")
    assert main(transfer(model, str(tmp_path / "m.csv"), "-o", str(tmp_path / "out"))) == 1
    assert "line 2, take 'x'" in one_line_error(capsys, "transfer")
    assert not (tmp_path / "out").exists()


# -- files that belong together ------------------------------------------------------------------------------

def test_an_export_and_its_card_appear_together_or_not_at_all(model, tmp_path, monkeypatch, capsys):
    real = Path.write_text

    def full_disk(self, *args, **kwargs):
        if self.name.startswith(".m.v1.json.tmp-"):
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return real(self, *args, **kwargs)
    monkeypatch.setattr(Path, "write_text", full_disk)
    assert main(["export-onnx", str(model), "-o", str(tmp_path / "m.onnx")]) == 1
    assert f"{tmp_path / 'm.v1.json'}: cannot write it (no space left" in one_line_error(capsys, "export-onnx")
    assert os.listdir(tmp_path) == []  # neither file, no temporary, no reservation


def test_a_failed_rename_puts_back_what_was_replaced(tmp_path, monkeypatch):
    from facts.toolkit.atomic import atomic_files

    (tmp_path / "a").write_text("old a")
    real = os.replace

    def failing(src, dst):
        if Path(dst).name == "b":
            raise OSError(errno.EIO, "Input/output error", str(dst))
        return real(src, dst)
    monkeypatch.setattr(atomic.os, "replace", failing)
    with pytest.raises(FactsError, match=r"b: cannot write it"), atomic_files(tmp_path / "a", tmp_path / "b") as tmps:
        for t in tmps:
            t.write_text("new")
    assert sorted(os.listdir(tmp_path)) == ["a"] and (tmp_path / "a").read_text() == "old a"


# -- a replaced link --------------------------------------------------------------------------------------------

def test_force_through_a_link_leaves_nothing_behind(tmp_path):
    corpus = write_corpus(tmp_path / "c", standard_takes(1))
    opts = BuildOptions(rig="arkit", val=0.25, seed=3)
    build_dataset(corpus, tmp_path / "ds1", opts)
    (tmp_path / "link").symlink_to(tmp_path / "ds1")
    assert main(["build-dataset", str(corpus), "-o", str(tmp_path / "link"), "--force", "--rig", "arkit",
                 "--val", "0.25", "--seed", "3"]) == 0
    assert hidden(tmp_path) == [] and (tmp_path / "link").is_dir() and not (tmp_path / "link").is_symlink()
    open_dataset(tmp_path / "link")
    open_dataset(tmp_path / "ds1")  # the folder the link named is untouched
