"""FACEGOOD's arrays as they ship (weights and names .npy, saved by Python 2), manifests over
them, and takes filed twice: what a user of such data sees from info, convert, manifest and
build-dataset."""

from __future__ import annotations

import json
import shutil
import warnings

import numpy as np
import pytest
from facegood_arrays import facegood_arrays

from facts.cli import main
from facts.toolkit.errors import FactsError
from facts.toolkit.formats import read_clip, write_clip
from facts.toolkit.manifest import read_manifest
from facts.toolkit.manifest_scan import scan_folder


@pytest.fixture()
def arrays(samples, tmp_path):
    return facegood_arrays(samples, tmp_path / "fg", frames=300)


def test_names_from_a_npy_or_json_and_no_numpy_warning(arrays, samples, tmp_path, capsys):
    weights, names = arrays
    csv = read_clip(samples / "facegood" / "facegood_1114_2_01.csv")
    as_json = tmp_path / "names.json"
    as_json.write_text(json.dumps({"names": list(csv.names)}))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # NumPy's Python-2 header warning would fail here
        for spec in (names, as_json):
            clip = read_clip(weights, names=str(spec), fps=30)
            assert clip.names == csv.names and np.array_equal(clip.values, csv.values[:300])
    assert main(["convert", str(weights), str(tmp_path / "fg.csv"), "--names", str(names), "--in-fps", "30"]) == 0
    assert capsys.readouterr().err == ""
    as_json.write_text(json.dumps([1, 2]))
    with pytest.raises(FactsError, match="list of strings"):
        read_clip(weights, names=str(as_json), fps=30)


def test_info_gives_a_names_file_its_real_shape(arrays, capsys):
    weights, names = arrays
    assert main(["info", str(names)]) == 0
    out = capsys.readouterr().out
    assert "names file (.npy of 116 strings, shape (116,))" in out and "brow_lower_l" in out
    assert main(["convert", str(names), "x.csv", "--in-fps", "30"]) == 1
    err = capsys.readouterr().err
    assert "a .npy of 116 strings (shape (116,)): a names file" in err and "(116, 1)" not in err


def test_fill_missing_says_how_many_controls_it_filled(arrays, tmp_path, capsys):
    weights, names = arrays
    assert main(["convert", str(weights), str(tmp_path / "arkit.csv"), "--names", str(names), "--in-fps", "30",
                 "--to-rig", "arkit", "--fill-missing"]) == 0
    out = capsys.readouterr().out
    assert "52 controls" in out and "--fill-missing: 46 of the 52 controls were not in bs_value_1114_2_01.npy" in out


def _corpus(samples, root):
    """Two emotions of FACEGOOD arrays (different lengths) with their names and audio."""
    for emotion, frames in (("calm", 200), ("loud", 260)):
        facegood_arrays(samples, root / emotion, frames=frames)
        shutil.copy(samples / "facegood" / "1114_2_01.wav", root / emotion / "1114_2_01.wav")
    return root


def test_manifest_walks_arrays_and_npz_pairing_audio_by_name(samples, tmp_path, capsys):
    root = _corpus(samples, tmp_path / "corpus")
    out = tmp_path / "m.csv"
    assert main(["manifest", str(root), "-o", str(out), "--pattern", "{emotion}/{take}.npy"]) == 1
    assert "pass --fps" in capsys.readouterr().err
    assert main(["manifest", str(root), "-o", str(out), "--pattern", "{emotion}/{take}.npy", "--fps", "30"]) == 0
    printed = capsys.readouterr().out
    assert "2 takes (2 with audio, 0 with a TextGrid)" in printed and "names files (not takes" in printed
    m = read_manifest(out)
    row = m.rows[0]
    assert row.take == "calm-bs_value_1114_2_01" and row.audio == root / "calm" / "1114_2_01.wav"
    assert row.names == str(root / "calm" / "bs_name.npy") and row.fps == 30.0
    assert row.aligned == root / "calm" / "bs_value_1114_2_01.aligned.npz"
    assert main(["build-dataset", str(out), "-o", str(tmp_path / "ds"), "--window", "30"]) == 1
    err = capsys.readouterr().err
    assert "no such file" in err and "bs_value_1114_2_01.aligned.npz" in err and "facts align --manifest" in err
    lines = out.read_text().splitlines()
    col = lines[1].split(",").index("aligned")
    out.write_text("\n".join(",".join(c for j, c in enumerate(line.split(",")) if j != col) if i else line
                             for i, line in enumerate(lines)) + "\n")
    assert main(["build-dataset", str(out), "-o", str(tmp_path / "ds"), "--window", "30", "--val", "0"]) == 0
    npz_root = tmp_path / "npz"
    (npz_root / "sad").mkdir(parents=True)
    write_clip(read_clip(samples / "livelinkface" / "S07-001.csv"), npz_root / "sad" / "s07.npz")
    scan = scan_folder(npz_root, "{emotion}/{take}.npz", tmp_path / "n.csv")
    assert [r["take"] for r in scan.rows] == ["sad-s07"] and "names" not in scan.rows[0]


def test_the_same_take_filed_twice_is_reported_and_refused_across_splits(samples, tmp_path, capsys):
    take = samples / "livelinkface" / "S07-001.csv"
    root = tmp_path / "takes"
    for split, emotion, name in (("train", "happy", "a"), ("train", "sad", "b"), ("val", "sad", "c")):
        (root / split / emotion).mkdir(parents=True, exist_ok=True)
        shutil.copy(take, root / split / emotion / f"{name}.csv")
    clip = read_clip(take)
    write_clip(clip.replace(values=clip.values * np.float32(0.5)), root / "val" / "sad" / "c.csv")
    out = tmp_path / "m.csv"
    pattern = "{split}/{emotion}/{take}.csv"
    assert main(["manifest", str(root), "-o", str(out), "--pattern", pattern]) == 0
    err = capsys.readouterr().err
    assert "take 'train-sad-b' (train/sad/b.csv) has the same values as take 'train-happy-a' (train/happy/a.csv)" in err
    assert main(["build-dataset", str(out), "-o", str(tmp_path / "ds"), "--window", "30"]) == 0
    assert "take 'train-sad-b' (line 4, split train) has the same values as take 'train-happy-a'" in \
        capsys.readouterr().err
    shutil.copy(take, root / "val" / "sad" / "c.csv")  # now a copy on the other side of the split (m.csv kept)
    assert main(["manifest", str(root), "-o", str(out), "--pattern", pattern, "--force"]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "take 'val-sad-c' (val/sad/c.csv) has the same values as take 'train-happy-a'" in err
    assert "both sides of a split (val and train)" in err
    assert main(["build-dataset", str(out), "-o", str(tmp_path / "ds2"), "--window", "30"]) == 1
    assert "both sides of a split (val and train)" in capsys.readouterr().err
