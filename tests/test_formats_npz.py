"""The facts.clip .npz: exact round trips, schema versions, telling it from aligned takes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from facts.phonemes.aligned import AlignedTake, write_aligned
from facts.phonemes.visemes import N_VISEMES
from facts.toolkit import format_npz
from facts.toolkit.clip import Clip
from facts.toolkit.errors import FactsError, FormatError, SchemaVersionError
from facts.toolkit.format_livelinkface import TIMECODES_KEY
from facts.toolkit.formats import detect_format, read_clip, write_clip

NO_NUL = st.characters(exclude_characters="\x00")


@settings(max_examples=30, deadline=None)
@given(data=st.data(), fps=st.floats(0.5, 1000.0), start=st.one_of(st.none(), st.text(NO_NUL, max_size=12)))
def test_property_round_trip(tmp_path_factory, data, fps, start):
    n = data.draw(st.integers(0, 6))
    names = data.draw(st.lists(st.text(NO_NUL, min_size=1, max_size=6).filter(str.strip), min_size=n, max_size=n,
                               unique=True))
    values = data.draw(arrays(np.float32, st.tuples(st.integers(1, 7), st.just(n)),
                              elements=st.floats(width=32, allow_nan=False, allow_infinity=False)))
    path = write_clip(Clip(values, tuple(names), fps, start), tmp_path_factory.mktemp("npz") / "c.npz")
    back = read_clip(path)
    assert back.names == tuple(names) and back.fps == fps and back.start_timecode == start
    assert np.array_equal(back.values, values) and back.values.dtype == np.float32


def test_nul_characters_are_refused_not_mangled(tmp_path):
    with pytest.raises(FactsError, match="NUL"):
        write_clip(Clip(np.zeros((1, 1), np.float32), ("a\x00",), 30), tmp_path / "n.npz")


def test_live_link_face_timecodes_travel_through_npz(samples, tmp_path):
    take = read_clip(samples / "livelinkface" / "S07-001.csv")
    back = read_clip(write_clip(take, tmp_path / "t.npz"))
    assert back.extras[TIMECODES_KEY] == take.extras[TIMECODES_KEY]
    again = write_clip(back, tmp_path / "t.csv")
    assert again.read_bytes() == (samples / "livelinkface" / "S07-001.csv").read_bytes()


def _aligned(tmp_path):
    probs = np.full((4, N_VISEMES), 1.0 / N_VISEMES, np.float32)
    take = AlignedTake(np.zeros((4, 3), np.float32), probs, np.arange(4) / 60.0, 60.0, ("a", "b", "c"), "test")
    return write_aligned(tmp_path / "take.aligned.npz", take)


def test_detection_tells_clips_from_aligned_takes(tmp_path):
    clip_path = write_clip(Clip(np.zeros((2, 1), np.float32), ("a",), 30), tmp_path / "c.npz")
    aligned = _aligned(tmp_path)
    assert detect_format(clip_path) == "npz"
    assert detect_format(aligned) == "aligned"
    with pytest.raises(FormatError, match="aligned take"):
        read_clip(aligned)
    with pytest.raises(FormatError, match="aligned take"):
        read_clip(aligned, format="npz")


def _with(tmp_path, **arrays_):
    base = {"schema": np.array("facts.clip"), "version": np.array(1), "values": np.zeros((2, 1), np.float32),
            "names": np.array(["a"]), "fps": np.array(30.0)}
    base.update(arrays_)
    p = tmp_path / "x.npz"
    np.savez(p, **{k: v for k, v in base.items() if v is not None})
    return p


def test_unknown_versions_and_malformed_files_are_refused(tmp_path):
    with pytest.raises(SchemaVersionError, match="version 2"):
        format_npz.read(_with(tmp_path, version=np.array(2)))
    with pytest.raises(FormatError, match="not a facts clip"):
        format_npz.read(_with(tmp_path, schema=np.array("other")))
    with pytest.raises(FormatError, match="no 'fps'"):
        format_npz.read(_with(tmp_path, fps=None))
    with pytest.raises(FormatError, match="float32"):
        format_npz.read(_with(tmp_path, values=np.zeros((2, 1))))
    with pytest.raises(FormatError, match="NaN") as e:
        format_npz.read(_with(tmp_path, values=np.array([[0.0], [np.nan]], np.float32)))
    assert e.value.frame == 1 and e.value.column == "a"
    with pytest.raises(FormatError, match="zero frames"):
        format_npz.read(_with(tmp_path, values=np.zeros((0, 1), np.float32)))
    with pytest.raises(FormatError, match="duplicate"):
        format_npz.read(_with(tmp_path, values=np.zeros((1, 2), np.float32), names=np.array(["a", "a"])))
    (tmp_path / "junk.npz").write_bytes(b"PK not really")
    with pytest.raises(FormatError, match="not a readable"):
        read_clip(tmp_path / "junk.npz")
    (tmp_path / "text.npz").write_text("a,b\n1,2\n")
    with pytest.raises(FormatError, match="not an .npz"):
        read_clip(tmp_path / "text.npz")


def _respelled(samples, tmp_path):
    """The real 30 Hz sample with the other header spelling (BlendshapeCount) and CRLF line ends."""
    text = (samples / "livelinkface" / "S07-001.csv").read_bytes()
    path = tmp_path / "respelled.csv"
    path.write_bytes(text.replace(b"BlendShapeCount", b"BlendshapeCount", 1).replace(b"\n", b"\r\n"))
    return path


def test_csv_through_npz_back_to_csv_gives_the_bytes_read(samples, tmp_path):
    for src in (_respelled(samples, tmp_path), samples / "facegood" / "facegood_1114_2_01.csv"):
        npz = write_clip(read_clip(src), tmp_path / f"{src.stem}.npz")
        back = write_clip(read_clip(npz), tmp_path / f"{src.stem}-back.csv")
        assert back.read_bytes() == src.read_bytes()


def test_npz_keeps_the_spelling_times_and_timing_when_values_change(samples, tmp_path):
    src = _respelled(samples, tmp_path)
    clip = read_clip(src)
    npz = read_clip(write_clip(clip, tmp_path / "a.npz"))
    np.testing.assert_array_equal(npz.row_times(), clip.row_times())
    assert npz.extras["frame_timing"] == clip.extras["frame_timing"]
    changed = npz.replace(values=npz.values * np.float32(0.5), names=tuple(n.lower() for n in npz.names))
    text = write_clip(changed, tmp_path / "changed.csv").read_text()
    assert text.startswith("Timecode,BlendshapeCount,") and text.split("\n")[1].startswith("12:27:47:47.169,61,")
