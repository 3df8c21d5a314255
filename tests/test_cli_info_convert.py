"""``facts info`` and ``facts convert`` through the real CLI entry point."""

from __future__ import annotations

import numpy as np

from facts.cli import main
from facts.phonemes.aligned import AlignedTake, write_aligned
from facts.phonemes.visemes import N_VISEMES
from facts.toolkit.arkit import ARKIT_52
from facts.toolkit.clip import Clip
from facts.toolkit.formats import read_clip, write_clip


def test_info_on_a_live_link_face_take(samples, capsys):
    assert main(["info", str(samples / "livelinkface" / "S07-001.csv")]) == 0
    out = capsys.readouterr().out
    assert "format: livelinkface" in out
    assert "frames: 2028  fps: 30  duration: 67.600 s  start timecode: 12:27:47:47.169" in out
    assert "rig: arkit (52/52 matched)" in out and "missing: none" in out and "unknown: none" in out
    assert "extra known columns: HeadYaw" in out
    assert "constant columns (3): HeadYaw, HeadPitch, HeadRoll" in out
    assert "MouthSmileLeft" in out  # the per-control table


def test_info_reports_range_problems_and_aligned_takes(tmp_path, capsys):
    values = np.zeros((10, 52), np.float32)
    values[:, ARKIT_52.index("jawOpen")] = np.linspace(0, 1.5, 10)
    clip_path = write_clip(Clip(values, ARKIT_52, 60.0), tmp_path / "c.npz")
    probs = np.full((4, N_VISEMES), 1.0 / N_VISEMES, np.float32)
    aligned = write_aligned(tmp_path / "a.npz", AlignedTake(np.zeros((4, 2), np.float32), probs,
                                                            np.arange(4) / 60, 60.0, ("a", "b"), "test"))
    assert main(["info", "--brief", str(clip_path), str(aligned)]) == 0
    out = capsys.readouterr().out
    assert "values outside 0..1 for arkit: jawOpen [0, 1.5]" in out
    assert "constant columns (51)" in out and "  control " not in out
    assert "format: facts aligned take" in out and "phone source: test" in out


def test_info_describes_checkpoints_and_says_what_is_wrong_with_other_safetensors(tmp_path, capsys):
    from safetensors.numpy import save_file

    from facts.devkit.tiny_models import make_checkpoint

    ours = make_checkpoint(tmp_path / "m.safetensors", "viseme")
    assert main(["info", str(ours)]) == 0
    assert "facts checkpoint" in capsys.readouterr().out
    other = tmp_path / "o.safetensors"
    save_file({"w": np.zeros(1, np.float32)}, str(other))
    assert main(["info", str(other)]) == 1  # one clear line about the safetensors, not "not a clip"
    err = capsys.readouterr().err
    assert err.startswith("facts info: error: ") and err.count("\n") == 1
    assert "without a facts checkpoint header" in err


def test_info_needs_a_rate_and_keeps_going_after_a_bad_file(tmp_path, samples, capsys):
    p = tmp_path / "norate.csv"
    p.write_text("a,b\n1,2\n3,4\n")
    assert main(["info", str(p)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no 'time' column" in err and "Traceback" not in err
    assert main(["info", "--fps", "24", str(p)]) == 0
    assert "fps: 24" in capsys.readouterr().out
    assert main(["info", str(tmp_path / "missing.csv"), str(samples / "facegood" / "facegood_1114_2_01.csv")]) == 1
    cap = capsys.readouterr()
    assert "no such file" in cap.err and "rig: custom (116/116 matched)" in cap.out


def test_convert_resamples_retargets_and_round_trips(samples, tmp_path, capsys):
    src = samples / "livelinkface" / "S07-001.csv"
    npz = tmp_path / "take60.npz"
    assert main(["convert", str(src), str(npz), "--fps", "60"]) == 0
    # The sample drops two frames (before rows 526 and 2005): resampled at the rows' real times,
    # the take covers 2030 rows' worth of time, 67.650 s, not 2028 rows' (67.600 s).
    assert "npz, 4059 frames at 60 fps (67.650 s), 61 controls" in capsys.readouterr().out
    clip = read_clip(npz)
    assert clip.fps == 60.0 and clip.start_timecode == "12:27:47:47.169"
    llf = tmp_path / "take60.csv"
    assert main(["convert", str(npz), str(llf)]) == 0
    back = read_clip(llf)
    assert back.fps == 60.0 and np.array_equal(back.values, clip.values)
    assert back.extras["llf_timecodes"][1] == "12:27:47:48.169"
    mh = tmp_path / "mh.json"
    assert main(["convert", str(src), str(mh), "--to-rig", "metahuman"]) == 0
    out = read_clip(mh)
    assert out.n_controls == 250 and out.fps == 30.0 and out.n_frames == 2028
    assert main(["convert", str(mh), str(tmp_path / "mh.tsv"), "--to-format", "csv"]) == 0
    assert np.array_equal(read_clip(tmp_path / "mh.tsv").values, out.values)


def test_convert_errors_are_one_line(samples, tmp_path, capsys):
    fg = samples / "facegood" / "facegood_1114_2_01.csv"
    assert main(["convert", str(fg), str(tmp_path / "x.csv"), "--to-format", "livelinkface"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("facts convert: error: ") and err.count("\n") == 1 and "ARKit shapes missing" in err
    assert not (tmp_path / "x.csv").exists()
    assert main(["convert", str(fg), str(tmp_path / "x.bin")]) == 1
    assert "cannot tell the format" in capsys.readouterr().err
    assert main(["convert", str(fg), str(tmp_path / "x.npz"), "--format", "nope"]) == 1
    assert "unknown format 'nope'" in capsys.readouterr().err


def test_info_describes_textgrids(tmp_path, capsys):
    from facts.phonemes.textgrid import Interval, TextGrid, write_textgrid

    tg = TextGrid(0.0, 1.0, {"phones": [Interval(0.0, 0.4, ""), Interval(0.4, 1.0, "AA1")]})
    write_textgrid(tmp_path / "a.TextGrid", tg)
    assert main(["info", str(tmp_path / "a.TextGrid")]) == 0
    out = capsys.readouterr().out
    assert "Praat TextGrid" in out and "interval tier 'phones': 2 intervals (1 labelled)" in out
