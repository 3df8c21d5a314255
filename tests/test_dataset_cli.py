"""``facts build-dataset`` and ``facts dataset-info`` from the command line."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from test_dataset_corpus import standard_takes, write_corpus

from facts.cli import main
from facts.datasets.store import open_dataset
from facts.toolkit.manifest import read_manifest


def test_build_then_info(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    manifest = write_corpus(tmp_path / "corpus", standard_takes(2))
    out = tmp_path / "ds"
    argv = [
        "build-dataset",
        str(manifest),
        "-o",
        str(out),
        "--rig",
        "arkit",
        "--styles",
        "emotion",
        "--val",
        "0.34",
        "--labels",
        "emotion=happy,neutral,sad,angry",
        "--window",
        "20",
        "--stride",
        "3",
        "--seed",
        "2",
    ]
    assert main(argv) == 0
    text = capsys.readouterr()
    assert "train: 8 takes" in text.out and "val: 4 takes" in text.out
    assert "labels angry are given but no take uses them" in text.err
    store = open_dataset(out)
    assert (
        store.window == 20
        and store.stride == 3
        and store.style_axes == [("emotion", ("angry", "happy", "neutral", "sad"))]
    )
    assert main(["build-dataset", str(manifest), "-o", str(out), "--rig", "arkit"]) == 1
    assert "already exists (pass --force" in capsys.readouterr().err
    assert main(["dataset-info", str(out), "--verify"]) == 0
    info = capsys.readouterr().out
    assert "emotion [0:4]: angry happy neutral sad" in info
    assert re.search(r"happy +0:\d\d\.\d +2 takes +\d+ windows", info) and "visemes: 12/12 takes" in info
    assert "jawOpen" in info and "verified" in info


def test_bad_manifest_line_is_one_error_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    manifest = write_corpus(tmp_path / "corpus", standard_takes(2))
    row = read_manifest(manifest).rows[3]
    row.animation.unlink()
    assert main(["build-dataset", str(manifest), "-o", str(tmp_path / "ds")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"line {row.line}, column 'animation'" in err
    assert not (tmp_path / "ds").exists()


def test_bad_labels_option(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["build-dataset", "m.csv", "-o", "x", "--labels", "emotion"])
    assert "expected AXIS=label" in capsys.readouterr().err


def test_synthetic_corpus_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from facts.synth.corpus import build_corpus

    manifest = build_corpus(
        tmp_path / "corpus", actors=2, emotions=("neutral", "happy"), sentences=1, seed=0, workers=1
    )
    assert main(["align", "--manifest", str(manifest), "--source", "textgrid"]) == 0
    assert main(["build-dataset", str(manifest), "-o", str(tmp_path / "ds"), "--val", "0.25"]) == 0
    store = open_dataset(tmp_path / "ds", verify=True)
    rows = read_manifest(manifest).rows
    assert store.rig == "arkit" and len(store.control_names) == 52  # Live Link Face rotations dropped
    assert len(store.takes) == len(rows) == 4 and store.takes.has_visemes.all()
    assert {a for a, _ in store.style_axes} == {"actor", "emotion"}
    assert store.splits["val"]["takes"] == 1
    assert set(store.takes.pair_group) == {rows[0].pair_group}
