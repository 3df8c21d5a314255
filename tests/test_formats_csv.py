"""Generic CSV clips and the exact number encoding shared by the text formats."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from facts.toolkit import format_csv
from facts.toolkit.clip import Clip
from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.formats import detect_format, read_clip, write_clip


def test_facegood_sample_parses_at_30_fps(samples):
    path = samples / "facegood" / "facegood_1114_2_01.csv"
    assert detect_format(path) == "csv"
    clip = read_clip(path)
    assert clip.n_frames == 3295 and clip.n_controls == 116
    assert clip.fps == 30.0
    assert clip.duration == pytest.approx(109.83, abs=0.01)
    assert clip.names[0] == "brow_lower_l" and "time" not in clip.names
    assert clip.values.min() >= 0.0 and clip.values.max() <= 1.0


@pytest.mark.parametrize("delim", [",", ";", "\t"])
@pytest.mark.parametrize("bom", [False, True])
def test_delimiters_and_bom(tmp_path, delim, bom):
    text = delim.join(["time", "jawOpen", "mouth smile"]) + "\n"
    text += "\n".join(delim.join([f"{i / 25:.6f}", f"{i / 10}", "0.5"]) for i in range(10)) + "\n"
    p = tmp_path / "t.csv"
    p.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode("utf-8"))
    clip = read_clip(p)
    assert clip.names == ("jawOpen", "mouth smile")
    assert clip.fps == 25.0
    assert np.allclose(clip.column("jawOpen"), np.arange(10) / 10)


def test_quoted_names_with_delimiters_inside(tmp_path):
    clip = Clip(np.ones((2, 2), np.float32), ("a;b;c", 'say "hi", twice'), 30.0)
    back = read_clip(write_clip(clip, tmp_path / "q.csv", format="csv"))
    assert back.names == clip.names and np.array_equal(back.values, clip.values)


def test_frame_column_or_none_needs_fps(tmp_path):
    p = tmp_path / "f.csv"
    p.write_text("frame,a,b\n0,1,2\n1,3,4\n2,5,6\n")
    with pytest.raises(FormatError, match="pass the rate"):
        read_clip(p)
    clip = read_clip(p, fps=24)
    assert clip.fps == 24.0 and clip.names == ("a", "b") and clip.n_frames == 3
    q = tmp_path / "plain.csv"
    q.write_text("a;b\n1;2\n")
    assert read_clip(q, fps=60).values.tolist() == [[1.0, 2.0]]


def test_fps_overrides_time_and_offset_is_kept(tmp_path):
    p = tmp_path / "o.csv"
    p.write_text("time,a\n12.5,0\n12.6,1\n12.7,2\n")
    clip = read_clip(p)
    assert clip.fps == 10.0 and clip.extras["csv_time_offset"] == 12.5
    assert read_clip(p, fps=50).fps == 50.0
    again = read_clip(write_clip(clip, tmp_path / "o2.csv"))
    assert again.extras["csv_time_offset"] == 12.5 and again.fps == 10.0


names_st = st.lists(st.from_regex(r"[A-Za-z][A-Za-z0-9_.\-]{0,11}", fullmatch=True)
                    .filter(lambda n: n.lower() not in ("time", "frame")),
                    min_size=1, max_size=6, unique=True)
fps_st = st.one_of(st.sampled_from([24.0, 25.0, 30000 / 1001, 30.0, 50.0, 60000 / 1001, 60.0]),
                   st.integers(1, 240).map(float),
                   st.integers(100, 24000).map(lambda k: k / 100))


@settings(max_examples=40, deadline=None)
@given(names=names_st, data=st.data(), fps=fps_st, tsv=st.booleans())
def test_property_round_trip(tmp_path_factory, names, data, fps, tsv):
    values = data.draw(arrays(np.float32, st.tuples(st.integers(2, 9), st.just(len(names))),
                              elements=st.floats(width=32, allow_nan=False, allow_infinity=False)))
    d = tmp_path_factory.mktemp("csv")
    clip = Clip(values, tuple(names), fps)
    first = read_clip(write_clip(clip, d / ("a.tsv" if tsv else "a.csv"), format="csv"))
    assert first.names == tuple(names)
    assert np.array_equal(first.values, values)
    assert first.fps == pytest.approx(fps, rel=3e-4)
    second = read_clip(write_clip(first, d / "b.csv", format="csv"))
    assert np.array_equal(second.values, first.values) and second.fps == first.fps


@settings(max_examples=60, deadline=None)
@given(arrays(np.float32, st.tuples(st.integers(1, 5), st.integers(1, 5)),
              elements=st.floats(width=32, allow_nan=False, allow_infinity=False)))
@example(np.array([[512.9839, 0.5]], np.float32))  # x * 1e10 ends in exactly .5: a decimal tie
def test_encode_rows_is_exact_and_fixed_where_it_can_be(values):
    text = format_csv.encode_rows(values).decode("ascii")
    cells = [row.split(",") for row in text.splitlines()]
    back = np.array(cells, dtype=np.float64).astype(np.float32)
    assert np.array_equal(back, values)
    assert np.array_equal(np.signbit(back), np.signbit(values))
    for row, vrow in zip(cells, values):
        for cell, v in zip(row, vrow):
            if np.float32(float("%.10f" % v)) == v and abs(v) < 1e5:
                assert cell == "%.10f" % v  # Epic's style wherever that is exact


@pytest.mark.parametrize("body, line, column, message", [
    ("time,a,b\n0,1,2\n0.1,nan,2\n", 3, "a", "NaN"),
    ("time,a,b\n0,1,2\n0.1,1,-inf\n", 3, "b", "infinite"),
    ("time,a,b\n0,1,2\n0.1,1,x\n", 3, "b", "not a number"),
    ("time,a,b\n0,1,2\n0.1,,2\n", 3, "a", "empty cell"),
    ("time,a,b\n0,1,2\n\n0.1,1\n", 4, "b", "ragged row"),
    ("time,a,b\n0,1,2\n0.1,1,2,3\n", 3, 4, "ragged row"),
    ("time,a,b\n0,1,2\n0.1,1,2\n0.05,1,2\n", 4, "time", "does not increase"),
    ("frame,a\n0,1\n2,1\n2,1\n", 4, "frame", "does not increase"),
    ("time,a,a\n0,1,2\n0.1,1,2\n", 1, "a", "duplicate"),
    ("time,a,,b\n0,1,2,3\n", 1, 3, "empty column name"),
])
def test_bad_input_names_file_line_and_column(tmp_path, body, line, column, message):
    p = tmp_path / "bad.csv"
    p.write_text(body)
    with pytest.raises(FormatError, match=message) as e:
        read_clip(p, fps=30)
    assert e.value.line == line and e.value.column == column
    # Value problems also name the frame (0-based) beside the file line.
    assert re.match(rf"{re.escape(str(p))}: line {line}, (frame \d+, )?column ", str(e.value))


def test_zero_frames_and_empty_file(tmp_path):
    p = tmp_path / "z.csv"
    p.write_text("time,a\n")
    with pytest.raises(FormatError, match="zero frames"):
        read_clip(p)
    p.write_text("")
    with pytest.raises(FormatError, match="empty file"):
        read_clip(p)


def test_names_that_would_not_read_back_are_refused(tmp_path):
    with pytest.raises(FactsError, match="time/frame"):
        write_clip(Clip(np.zeros((2, 1), np.float32), ("Time",), 30), tmp_path / "x.csv", format="csv")
