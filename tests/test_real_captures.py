"""Captures as users have them: lost rows, both header spellings, CRLF, dropped frames, exact rewriting.

Every file here is generated (or a bundled sample): rows of only a timecode and ``0`` where the
phone lost the face, ``BlendshapeCount`` headers, CRLF line endings, dropped and repeated rows.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facts.toolkit import format_livelinkface as llf
from facts.toolkit.arkit import LIVE_LINK_FACE_ORDER, LIVE_LINK_FACE_ROTATIONS
from facts.toolkit.curve_resample import resample_clip
from facts.toolkit.errors import FormatError
from facts.toolkit.formats import read_clip, write_clip
from facts.toolkit.lost import LOST_KEY, POLICY_KEY, fill_lost, lost_spans
from facts.toolkit.timecode import format_timecodes

NAMES = LIVE_LINK_FACE_ORDER + LIVE_LINK_FACE_ROTATIONS


def llf_text(n: int = 120, *, fps: float = 60.0, lost: tuple[tuple[int, int], ...] = (), count: str = "BlendShapeCount",
             newline: str = "\n", drop: tuple[int, ...] = (), seed: int = 0) -> tuple[str, np.ndarray]:
    """A Live Link Face take as Epic writes it (and its values), with lost and dropped rows."""
    rng = np.random.default_rng(seed)
    values = rng.random((n + len(drop), len(NAMES))).astype(np.float32)
    codes = format_timecodes(n + len(drop), fps, "10:00:00:00.000")
    keep = [i for i in range(n + len(drop)) if i not in drop]
    rows = []
    lost_rows = {i for a, b in lost for i in range(a, b)}
    for k, i in enumerate(keep):
        if k in lost_rows:
            rows.append(f"{codes[i]},0")
        else:
            rows.append(f"{codes[i]},61," + ",".join(f"{v:.10f}" for v in values[i].tolist()))
    header = ",".join(("Timecode", count) + NAMES)
    return newline.join([header] + rows) + newline, values[keep]


def write_take(tmp_path, name="take.csv", **kw) -> tuple:
    text, values = llf_text(**kw)
    path = tmp_path / name
    path.write_bytes(text.encode("ascii"))
    return path, values


def test_lost_rows_read_as_lost_frames_and_interpolate(tmp_path):
    path, values = write_take(tmp_path, lost=((20, 30), (100, 104)))
    clip = read_clip(path)
    mask = clip.extras[LOST_KEY]
    assert lost_spans(mask) == [(20, 30), (100, 104)]
    assert clip.extras[POLICY_KEY] == "interpolate"
    # Linear across the gap from frames 19 and 30.
    expected = values[19] + (values[30] - values[19]) * (5 + 1) / 11
    assert np.allclose(clip.values[25], expected, atol=1e-6)
    assert np.allclose(clip.values[~mask], values[~mask], atol=1e-9, rtol=0)


def test_hold_and_error_policies(tmp_path):
    path, values = write_take(tmp_path, lost=((0, 3), (50, 60)))
    hold = read_clip(path, lost="hold")
    assert np.array_equal(hold.values[55], values[49]) and np.array_equal(hold.values[1], values[3])
    with pytest.raises(FormatError, match="lost frame .*13 lost frames in 2 spans") as e:
        read_clip(path, lost="error")
    assert e.value.line == 2  # the first lost row, right after the header


def test_all_frames_lost_is_an_error(tmp_path):
    with pytest.raises(FormatError, match="every frame is lost"):
        read_clip(write_take(tmp_path, n=5, lost=((0, 5),))[0])


def test_a_row_with_some_values_missing_is_still_ragged(tmp_path):
    text, _ = llf_text(20)
    lines = text.split("\n")
    lines[5] = lines[5].rsplit(",", 3)[0]
    (tmp_path / "r.csv").write_text("\n".join(lines))
    with pytest.raises(FormatError, match="ragged row") as e:
        read_clip(tmp_path / "r.csv")
    assert e.value.line == 6


@pytest.mark.parametrize("count", ["BlendShapeCount", "BlendshapeCount"])
@pytest.mark.parametrize("newline", ["\n", "\r\n"])
def test_rewriting_gives_the_same_bytes(tmp_path, count, newline):
    path, _ = write_take(tmp_path, lost=((10, 14),), count=count, newline=newline, drop=(40,))
    out = write_clip(read_clip(path), tmp_path / "again.csv")
    assert out.read_bytes() == path.read_bytes()


@pytest.mark.parametrize("newline", ["\n", "\r\n"])
def test_changing_some_controls_changes_only_their_cells(tmp_path, newline):
    path, _ = write_take(tmp_path, lost=((10, 14),), count="BlendshapeCount", newline=newline)
    clip = read_clip(path)
    changed = [clip.index("JawOpen"), clip.index("MouthClose")]
    values = clip.values.copy()
    values[:, changed] = np.clip(values[:, changed] * 0.5 + 0.1, 0, 1)
    out = write_clip(clip.replace(values=values), tmp_path / "out.csv")
    a = path.read_bytes().split(b"\n")
    b = out.read_bytes().split(b"\n")
    assert len(a) == len(b) and a[0] == b[0]
    fields = [2 + j for j in changed]
    for i, (ra, rb) in enumerate(zip(a[1:], b[1:])):
        if ra.startswith(b"10:") and ra.rstrip(b"\r").endswith(b",0"):
            assert ra == rb  # a lost row, written back exactly as it came in
            continue
        ca, cb = ra.split(b","), rb.split(b",")
        assert [c for k, c in enumerate(ca) if k not in fields] == [c for k, c in enumerate(cb) if k not in fields]
    back = read_clip(out)
    live = ~back.extras[LOST_KEY]
    assert np.array_equal(back.values[live][:, changed], values[live][:, changed])


@pytest.mark.parametrize("name", ["S07-001.csv", "alex_rom_3.csv"])
def test_samples_keep_every_untouched_byte(samples, tmp_path, name):
    src = samples / "livelinkface" / name
    clip = read_clip(src)
    values = clip.values.copy()
    j = clip.index("JawOpen")
    values[:, j] = 1.0 - values[:, j]
    out = write_clip(clip.replace(values=values), tmp_path / name)
    for ra, rb in zip(src.read_bytes().split(b"\n"), out.read_bytes().split(b"\n"), strict=True):
        ca, cb = ra.split(b","), rb.split(b",")
        assert ca[: 2 + j] == cb[: 2 + j] and ca[3 + j:] == cb[3 + j:]


def test_canonical_writer_keeps_lost_rows_and_the_count_spelling(tmp_path):
    path, _ = write_take(tmp_path, lost=((5, 8),), count="BlendshapeCount")
    clip = read_clip(path)
    # Renamed controls: the source text no longer lines up, so Epic's layout is written.
    renamed = clip.replace(names=tuple(n[0].lower() + n[1:] if n in LIVE_LINK_FACE_ORDER else n for n in clip.names))
    out = write_clip(renamed, tmp_path / "canon.csv", format="livelinkface")
    lines = out.read_text().split("\n")
    assert lines[0].startswith("Timecode,BlendshapeCount,EyeBlinkLeft")
    assert lines[6] == f"{clip.extras[llf.TIMECODES_KEY][5]},0"
    back = read_clip(out)
    assert lost_spans(back.extras[LOST_KEY]) == [(5, 8)]


def test_timing_reports_nominal_measured_dropped_and_repeated(tmp_path):
    path, _ = write_take(tmp_path, n=200, fps=30.0, drop=(50, 51, 120))
    timing = read_clip(path).extras[llf.TIMING_KEY]
    assert timing.base == 60 and timing.step == 2 and timing.nominal_rate == 30
    assert timing.dropped == ((50, 2), (118, 1))
    assert timing.measured_rate == pytest.approx(199 * 30 / 202)
    text = path.read_text().split("\n")
    text[31] = text[30].split(",", 1)[0] + "," + text[31].split(",", 1)[1]  # row 30 repeats row 29's timecode
    path.write_text("\n".join(text))
    assert read_clip(path).extras[llf.TIMING_KEY].repeated == (30,)


def test_drifting_clock_reads_at_the_nominal_rate_and_resamples_at_real_times(tmp_path):
    # Rows about 1.002 base frames apart with a millisecond of jitter, as real 60 fps takes are.
    n = 600
    rng = np.random.default_rng(1)
    milli = np.rint(np.arange(n) * 1002 + rng.integers(0, 3, n)).astype(int) + 3600 * 60 * 1000
    codes = [f"{m // 216000000:02d}:{m // 3600000 % 60:02d}:{m // 60000 % 60:02d}:{m // 1000 % 60:02d}.{m % 1000:03d}"
             for m in milli.tolist()]
    values = rng.random((n, len(NAMES))).astype(np.float32)
    rows = [f"{c},61," + ",".join(f"{v:.10f}" for v in row) for c, row in zip(codes, values.tolist())]
    path = tmp_path / "drift.csv"
    path.write_text("\n".join([",".join(("Timecode", "BlendShapeCount") + NAMES)] + rows) + "\n")
    clip = read_clip(path)
    timing = clip.extras[llf.TIMING_KEY]
    assert clip.fps == 60.0 and timing.nominal_rate == 60 and timing.measured_rate == pytest.approx(59.88, abs=0.01)
    out = resample_clip(clip, 60.0)
    assert out.n_frames == round((clip.row_times()[-1] + 1 / 60) * 60)
    # Output frame j sits at j/60 s: between the rows either side of it in real time.
    t = clip.row_times()
    j = 500
    i = int(np.searchsorted(t, j / 60, side="right") - 1)
    w = (j / 60 - t[i]) / (t[i + 1] - t[i])
    assert np.allclose(out.values[j], values[i] * (1 - w) + values[i + 1] * w, atol=1e-5)


def test_dropped_frame_is_a_gap_not_a_shift(tmp_path):
    path, values = write_take(tmp_path, n=100, fps=30.0, drop=(40,))
    out = resample_clip(read_clip(path), 60.0)
    # Row 40 of the file is source frame 41: at 41/30 s, output frame 82.
    assert out.n_frames == 202
    assert np.allclose(out.values[82], values[40], atol=1e-6)
    assert np.allclose(out.values[20], values[10], atol=1e-6)


def test_generic_csv_rows_of_only_the_time_are_lost(tmp_path):
    p = tmp_path / "g.csv"
    p.write_bytes(b"time,a,b\r\n0.0,0.1,0.2\r\n0.1,,\r\n0.2\r\n0.3,0.4,0.8\r\n")
    clip = read_clip(p)
    assert lost_spans(clip.extras[LOST_KEY]) == [(1, 3)]
    assert np.allclose(clip.values[1], [0.2, 0.4]) and np.allclose(clip.values[2], [0.3, 0.6])
    assert write_clip(clip, tmp_path / "same.csv").read_bytes() == p.read_bytes()
    changed = clip.replace(values=clip.values * np.float32(0.5))
    text = write_clip(changed, tmp_path / "half.csv").read_bytes()
    assert text == b"time,a,b\r\n0.0,0.0500000007,0.1000000015\r\n0.1,,\r\n0.2\r\n0.3,0.2000000030,0.4000000060\r\n"


def test_a_huge_cell_names_line_and_frame_without_a_warning(tmp_path):
    p = tmp_path / "big.csv"
    rows = [f"{i / 30:.6f},{'1e40' if i == 10 else '0.5'}" for i in range(20)]
    p.write_text("time,jawOpen\n" + "\n".join(rows) + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning before the error
        with pytest.raises(FormatError, match="too large for float32") as e:
            read_clip(p)
    assert e.value.line == 12 and e.value.frame == 10
    assert "line 12, frame 10, column 'jawOpen'" in str(e.value)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.booleans(), min_size=3, max_size=40), st.sampled_from(["interpolate", "hold"]))
def test_fill_lost_keeps_tracked_frames_and_stays_in_their_range(mask, policy):
    mask = np.array(mask)
    if mask.all():
        mask[0] = False
    rng = np.random.default_rng(len(mask))
    values = rng.random((len(mask), 3))
    out = fill_lost(values, mask, policy)
    assert np.array_equal(out[~mask], values[~mask])
    lo, hi = values[~mask].min(axis=0), values[~mask].max(axis=0)
    assert (out >= lo - 1e-12).all() and (out <= hi + 1e-12).all()


def test_info_lists_lost_spans_and_timing(tmp_path, capsys):
    from facts.cli import main

    path, _ = write_take(tmp_path, n=300, fps=30.0, lost=((100, 130),), drop=(200,), count="BlendshapeCount")
    assert main(["info", str(path), "--brief"]) == 0
    out = capsys.readouterr().out
    assert "frames: 300  fps: 30  duration: 10.000 s" in out
    assert "timing: nominal 30 fps (timecode base 60, 2 frames a row), measured 29.90 fps" in out
    assert "tracking lost: 30 lost frames in 1 span: frames 100-129 (1.00 s)" in out
    assert "dropped frames: 1 (1 before frame 200)" in out


def test_info_ranges_leave_out_filled_lost_frames(tmp_path, capsys):
    from facts.cli import main

    (tmp_path / "t.csv").write_text("time,jawOpen,b\n0,0.2,0\n0.1,,\n0.2,0.4,1\n")
    assert main(["info", str(tmp_path / "t.csv"), "--brief"]) == 0
    assert "tracking lost: 1 lost frames in 1 span: frames 1-1" in capsys.readouterr().out
    clip = read_clip(tmp_path / "t.csv", lost="hold")
    assert clip.values[1].tolist() == pytest.approx([0.2, 0.0])


def test_build_dataset_never_windows_a_lost_span(tmp_path):
    from facts.datasets.build import BuildOptions, build_dataset
    from facts.datasets.store import open_dataset
    from facts.toolkit.manifest import write_manifest

    rows = []
    for k, lost in enumerate((((100, 130), (200, 210)), (), ((0, 20),))):
        path, _ = write_take(tmp_path, f"t{k}.csv", n=300, lost=lost, seed=k)
        rows.append({"take": f"t{k}", "animation": path.name, "emotion": ("a", "b", "a")[k],
                     "split": ("train", "train", "val")[k]})
    manifest = write_manifest(tmp_path / "m.csv", rows)
    warnings_seen: list[str] = []
    report = build_dataset(manifest, tmp_path / "ds", BuildOptions(window=30, val=0.5), on_warning=warnings_seen.append)
    store = open_dataset(tmp_path / "ds")
    # t0: tracked 0-100, 130-200 (70), 210-300 (90); t1 whole; t2: 20-300.
    assert store.takes.take == ("t0@0", "t0@130", "t0@210", "t1", "t2@20")
    assert store.takes.length.tolist() == [100, 70, 90, 300, 280]
    lost = report.meta["lost"]
    assert lost["frames_left_out"] == 60 and lost["takes"] == {"t0": [[100, 130], [200, 210]], "t2": [[0, 20]]}
    assert report.meta["build"]["lost"] == "leave-out"
    assert any("left out 60 frames" in w for w in warnings_seen)
    assert not any("--val" in w for w in warnings_seen)  # every row has a split: the fraction is unused
    for split in ("train", "val"):
        starts = store.window_starts(split)
        take = store.window_takes(split)
        assert np.all(starts + 30 <= store.takes.offset[take] + store.takes.length[take])
    assert any("lost tracking: left out 60 frames" in line for line in report.summary_lines())
    with pytest.raises(FormatError, match="lost frame"):
        build_dataset(manifest, tmp_path / "ds2", BuildOptions(window=30, lost="error"))


def test_bare_arrays_need_names_and_info_says_which_fit(tmp_path, capsys):
    from facts.cli import main
    from facts.toolkit.arkit import ARKIT_52
    from facts.toolkit.name_orders import ORDERS

    rng = np.random.default_rng(3)
    weights = rng.random((40, 52)).astype(np.float32)
    np.save(tmp_path / "w.npy", weights)
    assert main(["info", str(tmp_path / "w.npy"), "--fps", "30"]) == 1
    err = capsys.readouterr().err
    assert "52 columns fit the orders arkit, livelinkface, alphabetical, mediapipe; pass --names" in err
    mp = read_clip(tmp_path / "w.npy", fps=30, names="mediapipe")
    assert "_neutral" not in mp.names and mp.n_controls == 51
    assert np.array_equal(mp.column("jawOpen"), weights[:, ORDERS["mediapipe"][52].index("jawOpen")])
    ark = read_clip(tmp_path / "w.npy", fps=30, names="arkit")
    assert ark.names == ARKIT_52 and np.array_equal(ark.values, weights)
    with pytest.raises(FormatError, match="--names livelinkface has 52/61 columns but the array has 51"):
        np.save(tmp_path / "w51.npy", weights[:, :51])
        read_clip(tmp_path / "w51.npy", fps=30, names="livelinkface")
    (tmp_path / "names.txt").write_text("\n".join(f"c{i}" for i in range(52)))
    assert read_clip(tmp_path / "w.npy", fps=30, names=str(tmp_path / "names.txt")).names[3] == "c3"
    # Headerless CSV: the first row is numbers.
    text = "\n".join(",".join(f"{v:.6f}" for v in row) for row in weights[:, :51].tolist())
    (tmp_path / "h.csv").write_text(text + "\n")
    assert main(["info", str(tmp_path / "h.csv"), "--fps", "30"]) == 1
    assert "51 columns fit the orders arkit, alphabetical" in capsys.readouterr().err
    assert main(["info", str(tmp_path / "h.csv"), "--fps", "30", "--names", "alphabetical", "--brief"]) == 0
    assert "rig: arkit (51/52 matched)" in capsys.readouterr().out
    assert main(["convert", str(tmp_path / "w.npy"), str(tmp_path / "w.csv"), "--names", "livelinkface",
                 "--in-fps", "30"]) == 0
    assert read_clip(tmp_path / "w.csv").fps == 30


def test_mediapipe_csv_reads_as_arkit(tmp_path):
    from facts.toolkit.name_orders import ORDERS
    from facts.toolkit.rigs import detect_rig

    names = ORDERS["mediapipe"][52]
    rows = [",".join(["0.0"] + [f"{0.01 * (i + k) % 1:.4f}" for i in range(51)]) for k in range(10)]
    (tmp_path / "mp.csv").write_text("time," + ",".join(names) + "\n"
                                     + "\n".join(f"{k / 30:.5f}," + r for k, r in enumerate(rows)) + "\n")
    clip = read_clip(tmp_path / "mp.csv")
    assert "_neutral" not in clip.names and clip.n_controls == 51
    assert detect_rig(clip.names).profile.name == "arkit"


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 23), st.integers(0, 59), st.integers(0, 59), st.integers(0, 59),
                          st.one_of(st.none(), st.text("0123456789", min_size=1, max_size=7)),
                          st.sampled_from([":", ";"])), min_size=1, max_size=30))
def test_vectorised_timecodes_equal_the_row_parser(rows):
    from facts.toolkit.timecode import parse_timecode, parse_timecodes

    codes = [f"{h:02d}:{m:02d}:{s:02d}{sep}{f:02d}" + (f".{sub}" if sub is not None else "")
             for h, m, s, f, sub, sep in rows]
    expected = np.array([parse_timecode(c) for c in codes], dtype=np.float64)
    assert np.array_equal(parse_timecodes(codes), expected)


def test_bad_timecode_is_named_by_its_row(tmp_path):
    from facts.toolkit.timecode import TimecodeError, parse_timecodes

    codes = ["00:00:00:01.000", "00:00:00:02.", "00:00:00:03.000"]
    with pytest.raises(TimecodeError) as e:
        parse_timecodes(codes)
    assert e.value.row == 1


def test_generic_csv_sample_rewrites_to_the_same_bytes(samples, tmp_path):
    src = samples / "facegood" / "facegood_1114_2_01.csv"
    clip = read_clip(src)
    assert write_clip(clip, tmp_path / "fg.csv").read_bytes() == src.read_bytes()


def test_without_validation_best_is_the_final_checkpoint(tmp_path, capsys):
    from facts.cli import main
    from facts.toolkit.manifest import write_manifest

    rows = []
    for k in range(4):
        path, _ = write_take(tmp_path, f"t{k}.csv", n=120, seed=k)
        rows.append({"take": f"t{k}", "animation": path.name, "emotion": "ab"[k % 2], "split": "train"})
    manifest = write_manifest(tmp_path / "m.csv", rows)
    assert main(["build-dataset", str(manifest), "-o", str(tmp_path / "ds")]) == 0
    run = tmp_path / "run"
    assert main(["train", "style-classifier", "--data", str(tmp_path / "ds"), "--run", str(run), "steps=2",
                 "net.hidden=8", "net.enc_blocks=1", "batch_size=4", "device=cpu"]) == 0
    out = capsys.readouterr().out
    assert (run / "best.safetensors").read_bytes() == (run / "final.safetensors").read_bytes()
    assert "no validation metric: a copy of the final checkpoint" in out


def test_a_gap_over_a_second_is_a_timecode_jump(tmp_path):
    path, _ = write_take(tmp_path, n=200, fps=60.0, drop=tuple(range(100, 190)))
    timing = read_clip(path).extras[llf.TIMING_KEY]
    assert timing.jumps == ((100, pytest.approx(91 / 60)),) and not timing.dropped
    assert timing.problems() == ["timecode jumps: 1 (1.52 s before frame 100)"]
