"""facts manifest: labels from paths, pairing with WAV and TextGrid, errors on unmatched files."""

from __future__ import annotations

import pytest
from test_real_captures import write_take

from facts.cli import main
from facts.toolkit.errors import FactsError
from facts.toolkit.manifest import read_manifest
from facts.toolkit.manifest_scan import compile_pattern, scan_folder


def _folder(tmp_path):
    root = tmp_path / "captures"
    seed = 0
    for actor in ("A", "B"):
        for emotion in ("happy", "sad"):
            d = root / actor / emotion
            d.mkdir(parents=True)
            for take in ("001", "002"):
                seed += 1
                write_take(d, f"{take}.csv", n=60, seed=seed)
    (root / "A" / "happy" / "001.wav").write_bytes(b"RIFF")
    (root / "A" / "happy" / "001.TextGrid").write_text("x")
    (root / "README.md").write_text("not a take")
    return root


def test_manifest_from_a_folder(tmp_path, capsys):
    root = _folder(tmp_path)
    out = root / "manifest.csv"
    assert main(["manifest", str(root), "-o", str(out), "--pattern", "{actor}/{emotion}/{take}.csv"]) == 0
    printed = capsys.readouterr().out
    assert "8 takes (1 with audio, 1 with a TextGrid)" in printed
    assert "actor: 2 labels: A (4), B (4)" in printed and "emotion: 2 labels: happy (4), sad (4)" in printed
    m = read_manifest(out)
    assert m.style_axes == ("actor", "emotion")
    assert [r.take for r in m.rows][:2] == ["A-happy-001", "A-happy-002"]
    first = m.rows[0]
    assert first.animation == root / "A" / "happy" / "001.csv"
    assert first.audio == root / "A" / "happy" / "001.wav" and first.textgrid == root / "A" / "happy" / "001.TextGrid"
    assert first.aligned == root / "A" / "happy" / "001.aligned.npz"
    assert m.rows[1].audio is None and m.rows[1].aligned is None
    assert out.read_text().startswith("# facts.manifest 1\n")
    assert main(["manifest", str(root), "-o", str(out), "--pattern", "{actor}/{emotion}/{take}.csv"]) == 1
    assert "already exists" in capsys.readouterr().err


def test_a_folder_without_audio_goes_straight_to_build_dataset(tmp_path, capsys):
    root = _folder(tmp_path)
    for p in list(root.rglob("*.wav")) + list(root.rglob("*.TextGrid")):
        p.unlink()
    out = tmp_path / "m.csv"
    assert main(["manifest", str(root), "-o", str(out), "--pattern", "{actor}/{emotion}/{take}.csv"]) == 0
    assert main(["build-dataset", str(out), "-o", str(tmp_path / "ds"), "--styles", "emotion", "--window", "20"]) == 0
    assert "styles: emotion (happy, sad)" in capsys.readouterr().out


def test_unmatched_file_is_an_error(tmp_path):
    root = _folder(tmp_path)
    write_take(root / "A", "stray.csv", n=10)
    with pytest.raises(FactsError, match="stray.csv: does not match --pattern"):
        scan_folder(root, "{actor}/{emotion}/{take}.csv", tmp_path / "m.csv")


def test_pattern_fields_and_columns(tmp_path):
    regex, names = compile_pattern("{split}/{emotion}_{_}_{take}.csv")
    assert names == ("split", "emotion", "take")
    assert regex.match("train/happy_x_01.csv").groupdict() == {"split": "train", "emotion": "happy", "take": "01"}
    assert regex.match("train/happy_01.csv") is None
    for bad in ("take.csv", "{a}/{a}.csv", "{animation}/{take}.csv", "{1x}.csv"):
        with pytest.raises(FactsError):
            compile_pattern(bad)
    d = tmp_path / "t"
    (d / "train").mkdir(parents=True)
    write_take(d / "train", "happy_x_01.csv", n=10)
    scan = scan_folder(d, "{split}/{emotion}_{_}_{take}.csv", tmp_path / "m.csv")
    assert scan.rows[0]["split"] == "train" and scan.axes == ("emotion",)
    assert scan.rows[0]["take"] == "train-happy-01"


def test_same_take_id_twice_is_an_error(tmp_path):
    root = _folder(tmp_path)
    with pytest.raises(FactsError, match="take id '001' again"):
        scan_folder(root, "{_}/{_}/{take}.csv", tmp_path / "m.csv")
