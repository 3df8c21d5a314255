"""Faults of inputs: pipes and devices, declared sizes, huge and sparse files, CSV fields the
``csv`` module refuses, odd line ends, JSON nested to any depth, absurd rates, frozen
timecodes, and the messages of a few errors that did not name their file.

Every case ends in one line naming the file (and line or column where there is one), exit
status 1, and nothing written. Calls that could block or grow without end run under
:func:`bounded` so a regression fails instead of hanging the suite.
"""

from __future__ import annotations

import errno
import io
import json
import os
import signal
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import torch
from test_dataset_corpus import standard_takes, write_corpus
from test_faults import _clip_members, _npy, _npz, one_line_error
from test_train_trainer import TINY, write_synthetic_store

from facts.cli import main
from facts.devkit.tiny_models import make_checkpoint
from facts.phonemes.sources.align_job import _read_audio_16k
from facts.phonemes.textgrid import read_textgrid
from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.formats import read_clip
from facts.toolkit.manifest import read_manifest
from facts.toolkit.wav import write_wav
from facts.train import metrics_log
from facts.train.checkpoint import read_header

TAKE = "livelinkface/S07-001.csv"
DEEP = "[" * 100_000 + "]" * 100_000


class Hung(Exception):
    """A call that ran past its time (not an OSError, so no reader's handler takes it for one)."""


@contextmanager
def bounded(seconds: float = 20.0) -> Iterator[None]:
    """Fail with :class:`Hung` (instead of hanging) when the block runs past ``seconds``."""
    def expired(signum, frame):
        raise Hung(f"still running after {seconds:g} s")
    old = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("model") / "g.safetensors")


def transfer(model: Path, *args: str) -> list[str]:
    return ["transfer", *args, "--model", str(model), "--backend", "torch", "--style", "emotion=happy,actor=A"]


# -- pipes, devices and folders as inputs --------------------------------------------------------------

@pytest.fixture
def fifo(tmp_path) -> Path:
    path = tmp_path / "f.csv"
    os.mkfifo(path)
    return path


def test_a_fifo_given_as_an_input_is_refused_at_once(fifo, tmp_path, capsys):
    for argv in (["info", str(fifo)], ["convert", str(fifo), str(tmp_path / "o.npz")],
                 ["live", "--replay", str(fifo), "--send", "127.0.0.1:9"],
                 ["build-dataset", str(fifo), "-o", str(tmp_path / "ds")]):
        with bounded():
            assert main(argv) == 1
        assert f"{fifo}: is a FIFO (named pipe), not a file" in one_line_error(capsys, argv[0])
    assert sorted(os.listdir(tmp_path)) == ["f.csv"]


def test_a_fifo_named_by_a_manifest_is_refused_naming_the_row(fifo, model, tmp_path, capsys):
    (tmp_path / "m.csv").write_text("take,animation\nt,f.csv\n")
    with bounded():
        assert main(transfer(model, str(tmp_path / "m.csv"), "-o", str(tmp_path / "out"))) == 1
    line = one_line_error(capsys, "transfer")
    assert "m.csv: line 2, take 't'" in line and "is a FIFO (named pipe)" in line
    corpus = write_corpus(tmp_path / "c", standard_takes(1))
    os.unlink(corpus.parent / "happy-a1-0.npz")
    os.mkfifo(corpus.parent / "happy-a1-0.npz")
    with bounded():
        assert main(["build-dataset", str(corpus), "-o", str(tmp_path / "ds"), "--rig", "arkit"]) == 1
    assert "is a FIFO (named pipe)" in one_line_error(capsys, "build-dataset")
    assert not (tmp_path / "ds").exists() and not (tmp_path / "out").exists()


def test_a_device_or_folder_is_called_what_it_is(model, tmp_path, capsys):
    (tmp_path / "m.csv").write_text(f"take,animation\nt,{os.devnull}\n")
    with bounded():
        assert main(transfer(model, str(tmp_path / "m.csv"), "-o", str(tmp_path / "out"))) == 1
    assert "/dev/null: is a character device" in one_line_error(capsys, "transfer")
    assert main(["info", "/dev/zero"]) == 1
    assert "/dev/zero: is a character device" in one_line_error(capsys, "info")
    for what in (tmp_path, Path("/dev/zero")):
        assert main(transfer(what, str(tmp_path / "m.csv"), "-o", str(tmp_path / "o"))) == 1
        line = one_line_error(capsys, "transfer")
        assert "no such" not in line and (" a folder" in line or "a character device" in line)


# -- declared sizes, huge and sparse files ----------------------------------------------------------------

def _zero_size_items(shape: tuple[int, ...]) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<U0", "fortran_order": False, "shape": shape})
    return buf.getvalue()


def test_a_trillion_items_of_zero_bytes_are_refused(tmp_path, capsys):
    members = _clip_members(llf_timecodes=_zero_size_items((10**12,)), llf_timecode_base=_npy(np.array(60)))
    p = _npz(tmp_path / "c.npz", members, compress=True)
    assert p.stat().st_size < 20_000
    with bounded():
        assert main(["info", str(p)]) == 1
    assert "member 'llf_timecodes' declares shape [1000000000000] of <U0" in one_line_error(capsys, "info")
    bare = tmp_path / "w.npy"
    bare.write_bytes(_zero_size_items((10**12, 1)))
    with bounded(), pytest.raises(FormatError, match="declares shape"):
        read_clip(bare, fps=30, names="arkit")


def _sparse(path: Path, size: int, head: bytes = b"") -> Path:
    with open(path, "wb") as f:
        f.write(head)
        f.truncate(size)
    return path


def test_a_huge_sparse_take_is_not_read_to_tell_it_from_a_manifest(model, tmp_path, capsys):
    take = _sparse(tmp_path / "take.csv", 2 * 10**9)
    with bounded():
        assert main(transfer(model, str(take), "-o", str(tmp_path / "o.csv"))) == 1
    assert "take.csv: a binary file" in one_line_error(capsys, "transfer")
    manifest = _sparse(tmp_path / "m.csv", 2 * 10**9, b"take,animation\nt,t.csv\n")
    with bounded():
        assert main(transfer(model, str(manifest), "-o", str(tmp_path / "out"))) == 1
    assert "m.csv: holds 2.0 GB, more than the" in one_line_error(capsys, "transfer")
    assert sorted(os.listdir(tmp_path)) == ["m.csv", "take.csv"]


# -- CSV fields the csv module refuses, CR-only line ends ------------------------------------------------------

BIG = "x" * 200_000


@pytest.mark.parametrize("text,line", [
    (f"jawOpen,{BIG}\n0.1,0.2\n0.3,0.4\n", 1),  # the header
    (f'time,jawOpen\n0.0,0.1\n0.1,"{BIG}"\n', 3),  # a data row, read by the careful parser
])
def test_a_field_over_the_csv_limit_names_its_line(tmp_path, capsys, text, line):
    p = tmp_path / "t.csv"
    p.write_text(text)
    with pytest.raises(FormatError, match=rf"t\.csv: line {line}: not readable as CSV \(field larger"):
        read_clip(p, fps=None if "time" in text else 30)
    assert main(["info", str(p), "--fps", "30"]) == 1
    assert f"t.csv: line {line}: not readable as CSV" in one_line_error(capsys, "info")


def test_a_manifest_cell_over_the_csv_limit_names_its_line(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text(f'take,animation,sentence\nt,t.csv,ok\nu,u.csv,"{BIG}"\n')
    with pytest.raises(FormatError, match=r"m\.csv: line 3: not readable as CSV"):
        read_manifest(p)


def test_cr_only_line_ends_are_refused_with_a_hint(samples, tmp_path, capsys):
    for name, text in (("g.csv", "time,jawOpen\r0,0.1\r0.1,0.2\r"),
                       ("l.csv", (samples / TAKE).read_text().replace("\r\n", "\n").replace("\n", "\r"))):
        (tmp_path / name).write_text(text, newline="")
        assert main(["info", str(tmp_path / name)]) == 1
        assert f"{name}: line 1: its lines end in carriage returns (CR) alone" in one_line_error(capsys, "info")


# -- JSON nested to any depth --------------------------------------------------------------------------------------

def test_json_nested_a_hundred_thousand_deep_is_one_line(tmp_path, capsys):
    m = tmp_path / "m.jsonl"
    m.write_text(json.dumps({"take": "t", "animation": "t.csv"}) + "\n" + DEEP + "\n")
    with pytest.raises(FormatError, match=r"m\.jsonl: line 2: the line nests 100000 levels deep"):
        read_manifest(m)
    a2f = tmp_path / "a.json"
    a2f.write_text('{"exportFps": 60, "weightMat": ' + DEEP + "}")
    assert main(["info", str(a2f)]) == 1
    assert "a.json: the file nests 100001 levels deep" in one_line_error(capsys, "info")
    from safetensors.torch import save_file

    ckpt = tmp_path / "c.safetensors"
    save_file({"w": torch.zeros(1)}, str(ckpt), metadata={"facts": DEEP})
    with pytest.raises(FormatError, match="the checkpoint header nests 100000 levels deep"):
        read_header(ckpt)
    assert main(["info", str(ckpt)]) == 1
    assert "c.safetensors: the checkpoint header nests" in one_line_error(capsys, "info")


# -- rates, timecodes, TextGrid numbers ----------------------------------------------------------------------------

def test_an_audio2face_rate_past_the_limit_is_refused(tmp_path, capsys):
    a2f = tmp_path / "a.json"
    a2f.write_text(json.dumps({"exportFps": 1e308, "numPoses": 1, "numFrames": 2, "facsNames": ["jawOpen"],
                               "weightMat": [[0.1], [0.2]]}))
    assert main(["convert", str(a2f), str(tmp_path / "o.csv")]) == 1
    assert "column 'exportFps': exportFps must be a frame rate above 0 and at most 1000" in one_line_error(
        capsys, "convert")
    assert sorted(os.listdir(tmp_path)) == ["a.json"]


def test_rows_that_all_carry_one_timecode_give_no_rate(samples, tmp_path, capsys):
    lines = (samples / TAKE).read_text().splitlines()
    first = lines[1].split(",", 1)[0]
    frozen = [lines[0]] + [first + "," + line.split(",", 1)[1] for line in lines[1:]]
    p = tmp_path / "frozen.csv"
    p.write_text("\n".join(frozen) + "\n")
    assert main(["info", str(p), "--brief"]) == 1
    assert f"line 3, column 'Timecode': every row has the timecode {first}" in one_line_error(capsys, "info")
    clip = read_clip(p, fps=60)
    assert clip.fps == 60 and np.allclose(np.diff(clip.row_times()), 1 / 60)


def test_a_textgrid_nan_is_reported_on_its_own_line(tmp_path):
    p = tmp_path / "t.TextGrid"
    p.write_text('File type = "ooTextFile"\nObject class = "TextGrid"\n\nxmin = 0\nxmax = nan\ntiers? <absent>\n')
    with pytest.raises(FormatError, match=r"t\.TextGrid: line 5: xmax = nan: a time must be a finite number"):
        read_textgrid(p)
    p.write_text(p.read_text().replace("nan", "1e999"))
    with pytest.raises(FormatError, match=r"line 5: the TextGrid's xmax must be a finite number of seconds"):
        read_textgrid(p)


# -- errors that did not name their file -----------------------------------------------------------------------------

def test_audio_errors_name_the_file(tmp_path):
    slow = write_wav(tmp_path / "slow.wav", np.zeros(8, np.float32), 1)
    with pytest.raises(FactsError, match=r"^.*slow\.wav: resampling 1 Hz to 16000 Hz"):
        _read_audio_16k(slow)
    empty = write_wav(tmp_path / "empty.wav", np.zeros(0, np.float32), 16000)
    with pytest.raises(FactsError, match=r"empty\.wav: the audio is empty"):
        _read_audio_16k(empty)
    pocketsphinx = pytest.importorskip("facts.phonemes.sources.pocketsphinx_aligner")
    from facts.toolkit.wav import read_audio

    with pytest.raises(FactsError, match=r"empty\.wav: the audio has no samples"):
        pocketsphinx._pcm16(read_audio(empty))


def test_a_run_folder_that_refuses_the_metrics_stops_in_one_line(tmp_path, monkeypatch, capsys):
    ds = write_synthetic_store(tmp_path / "ds", n_takes=6, frames=60)

    def read_only(path, mode="r", *args, **kwargs):
        if "a" in mode:
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return open(path, mode, *args, **kwargs)
    monkeypatch.setattr(metrics_log, "open", read_only, raising=False)
    run = tmp_path / "r"
    assert main(["train", "viseme", "--data", str(ds), "--run", str(run), *TINY, "steps=5", "log.every=5",
                 "val.every=0", "threads=1"]) == 1
    assert f"{run / 'metrics.jsonl'}: cannot append the step 5 metrics (permission denied)" in one_line_error(
        capsys, "train")


def test_a_damaged_metrics_row_is_named_on_resume(tmp_path):
    log = tmp_path / "metrics.jsonl"
    log.write_text('{"step": 1}\n' + DEEP + "\n")
    with pytest.raises(FormatError, match=r"metrics\.jsonl: line 2: the metrics row nests"):
        metrics_log.truncate_metrics(log, 1)
    assert log.read_text().startswith('{"step": 1}')


def test_a_zip_with_a_member_of_zero_byte_items_is_refused_by_schema_sniffing_too(tmp_path):
    p = tmp_path / "w.npz"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("schema.npy", _zero_size_items((10**12,)))
    from facts.toolkit.versioned_npz import schema_of

    with bounded():
        assert schema_of(p) is None

