"""Live Link Face CSV: the real samples, exact round trips, generated timecodes, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from facts.toolkit import format_livelinkface as llf
from facts.toolkit.arkit import ARKIT_52, LIVE_LINK_FACE_ORDER, LIVE_LINK_FACE_ROTATIONS
from facts.toolkit.clip import Clip
from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.formats import detect_format, read_clip, write_clip
from facts.toolkit.timecode import format_timecodes, infer_base_rate, timecodes_to_frames

HEADER = ",".join(("Timecode", "BlendShapeCount") + LIVE_LINK_FACE_ORDER + LIVE_LINK_FACE_ROTATIONS)


@pytest.mark.parametrize("name, rows, seconds, start", [
    ("S07-001.csv", 2028, 67.6, "12:27:47:47.169"),
    ("alex_rom_3.csv", 4030, 4030 / 30, "13:13:04:31.652"),
])
def test_real_samples_parse_at_30_hz(samples, name, rows, seconds, start):
    path = samples / "livelinkface" / name
    assert detect_format(path) == "livelinkface"
    clip = read_clip(path)
    assert clip.n_frames == rows
    assert clip.fps == 30.0
    assert clip.duration == pytest.approx(seconds)
    assert clip.names == LIVE_LINK_FACE_ORDER + LIVE_LINK_FACE_ROTATIONS
    assert clip.start_timecode == start
    assert len(clip.extras[llf.TIMECODES_KEY]) == rows
    assert clip.extras[llf.BASE_KEY] == 60


def test_rewriting_epics_file_gives_the_same_bytes(samples, tmp_path):
    src = samples / "livelinkface" / "S07-001.csv"
    out = write_clip(read_clip(src), tmp_path / "again.csv")
    assert out.read_bytes() == src.read_bytes()


def test_read_write_read_keeps_values_names_and_timecodes(samples, tmp_path):
    first = read_clip(samples / "livelinkface" / "alex_rom_3.csv")
    again = read_clip(write_clip(first, tmp_path / "a.csv"))
    assert np.array_equal(first.values, again.values)
    assert again.names == first.names and again.fps == first.fps
    assert again.extras[llf.TIMECODES_KEY] == first.extras[llf.TIMECODES_KEY]


def _arkit_clip(values, fps, start=None, names=ARKIT_52):
    return Clip(values, names, fps, start)


@pytest.mark.parametrize("fps", [24.0, 25.0, 30000 / 1001, 30.0, 50.0, 60000 / 1001, 60.0])
def test_generated_timecodes_give_the_rate_back(tmp_path, fps):
    rng = np.random.default_rng(0)
    clip = _arkit_clip(rng.random((200, 52), dtype=np.float32), fps)
    back = read_clip(write_clip(clip, tmp_path / "gen.csv"))
    assert back.fps == fps
    assert back.start_timecode == "00:00:00:00.000"
    # canonical ARKit order in, Epic's order out: same values by control
    idx = {n.lower(): i for i, n in enumerate(back.names)}
    for j, name in enumerate(ARKIT_52):
        assert np.array_equal(back.values[:, idx[name.lower()]], clip.values[:, j])
    rot = [idx[r.lower()] for r in LIVE_LINK_FACE_ROTATIONS]
    assert not back.values[:, rot].any()  # rotations absent: written as zeros


@pytest.mark.parametrize("fps", [37.31, 12.5, 90.0, 120000 / 1001])
def test_evenly_spaced_rows_measure_unusual_rates(tmp_path, fps):
    clip = _arkit_clip(np.zeros((300, 52), np.float32), fps)
    assert read_clip(write_clip(clip, tmp_path / "r.csv")).fps == fps


def test_start_timecode_and_60fps_rows_step_one_frame(tmp_path):
    clip = _arkit_clip(np.zeros((130, 52), np.float32), 60.0, start="01:02:03:58.000")
    text = write_clip(clip, tmp_path / "s.csv").read_text().splitlines()
    codes = [line.split(",")[0] for line in text[1:4]]
    assert codes == ["01:02:03:58.000", "01:02:03:59.000", "01:02:04:00.000"]
    assert text[1].split(",")[1] == "61"
    assert text[0] == HEADER


def test_timecodes_wrap_midnight_and_base_is_inferred():
    codes = format_timecodes(5, 30.0, "23:59:59:56.000")
    assert codes[-1] == "00:00:00:04.000"
    frames = timecodes_to_frames(codes, 60)
    assert np.allclose(np.diff(frames), 2.0)
    assert infer_base_rate(format_timecodes(100, 25.0, base=25)) == 25
    assert infer_base_rate(format_timecodes(100, 30.0)) == 60


def test_any_arkit_spelling_is_written(tmp_path):
    names = tuple(n[0].lower() + n[1:] for n in LIVE_LINK_FACE_ORDER)
    names = tuple(n.replace("Left", "_L").replace("Right", "_R") for n in names)
    clip = _arkit_clip(np.full((3, 52), 0.25, np.float32), 30.0, names=names)
    back = read_clip(write_clip(clip, tmp_path / "a.csv"))
    assert back.names[:52] == LIVE_LINK_FACE_ORDER
    assert np.all(back.values[:, :52] == np.float32(0.25))


def test_missing_or_foreign_columns_refuse_to_write(tmp_path):
    with pytest.raises(FactsError, match="ARKit shapes missing.*tongueOut"):
        llf.write(Clip(np.zeros((2, 51), np.float32), ARKIT_52[:-1], 30.0), tmp_path / "m.csv")
    with pytest.raises(FactsError, match="not ARKit shapes.*wiggle"):
        llf.write(Clip(np.zeros((2, 53), np.float32), ARKIT_52 + ("wiggle",), 30.0), tmp_path / "u.csv")


cells = st.one_of(
    st.floats(-1.0, 1.0, width=32),
    st.floats(width=32, allow_nan=False, allow_infinity=False),
    # float32-exact values only: hypothesis refuses an element the dtype would round
    st.sampled_from([float(np.float32(v)) for v in (0.0, -0.0, 1e-12, 2.0**-11, 0.1, 1.0)]),
)


@settings(max_examples=25, deadline=None)
@given(values=arrays(np.float32, st.tuples(st.integers(2, 12), st.just(61)), elements=cells),
       fps=st.sampled_from([24.0, 30.0, 60.0, 30000 / 1001, 50.0]))
def test_property_round_trip_is_exact(tmp_path_factory, values, fps):
    d = tmp_path_factory.mktemp("llf")
    clip = Clip(values, LIVE_LINK_FACE_ORDER + LIVE_LINK_FACE_ROTATIONS, fps)
    first = read_clip(write_clip(clip, d / "a.csv"))
    assert np.array_equal(first.values, values)
    assert np.array_equal(np.signbit(first.values), np.signbit(values))
    assert first.fps == fps
    second = read_clip(write_clip(first, d / "b.csv"))
    assert np.array_equal(second.values, first.values)
    assert second.extras[llf.TIMECODES_KEY] == first.extras[llf.TIMECODES_KEY]


def _rows(n=3):
    return [f"00:00:00:{2 * i:02d}.000,61," + ",".join(["0.5"] * 61) for i in range(n)]


def _write(tmp_path, header, rows):
    p = tmp_path / "bad.csv"
    p.write_text("\n".join([header] + rows) + "\n")
    return p


@pytest.mark.parametrize("mutate, line, column, message", [
    (lambda r: r.__setitem__(1, r[1].replace("0.5", "nan", 1)), 3, "EyeBlinkLeft", "NaN"),
    (lambda r: r.__setitem__(1, r[1].replace("0.5", "inf", 1)), 3, "EyeBlinkLeft", "infinite"),
    (lambda r: r.__setitem__(2, r[2].replace("0.5", "abc", 1)), 4, "EyeBlinkLeft", "not a number"),
    (lambda r: r.__setitem__(0, r[0].rsplit(",", 1)[0]), 2, "RightEyeRoll", "ragged row"),
    (lambda r: r.__setitem__(2, r[2].replace("00:00:00:04", "00:00:00:01")), 4, "Timecode", "time must not go back"),
    (lambda r: r.__setitem__(1, "12:xx" + r[1][5:]), 3, "Timecode", "not HH:MM:SS"),
])
def test_bad_rows_name_file_line_and_column(tmp_path, mutate, line, column, message):
    rows = _rows()
    mutate(rows)
    path = _write(tmp_path, HEADER, rows)
    with pytest.raises(FormatError, match=message) as e:
        read_clip(path)
    assert e.value.path == str(path) and e.value.line == line and e.value.column == column
    assert str(path) in str(e.value) and f"line {line}" in str(e.value) and repr(column) in str(e.value)


def test_bad_headers_and_zero_frames(tmp_path):
    dup = HEADER.replace("EyeWideLeft", "EyeBlinkLeft")
    with pytest.raises(FormatError, match="duplicate") as e:
        read_clip(_write(tmp_path, dup, _rows()))
    assert e.value.line == 1 and e.value.column == "EyeBlinkLeft"
    empty = HEADER.replace(",EyeWideLeft,", ",,")
    with pytest.raises(FormatError, match="empty column name") as e:
        read_clip(_write(tmp_path, empty, _rows()))
    assert e.value.line == 1 and e.value.column == 9
    with pytest.raises(FormatError, match="zero frames") as e:
        read_clip(_write(tmp_path, HEADER, []))
    assert str(tmp_path / "bad.csv") in str(e.value)
