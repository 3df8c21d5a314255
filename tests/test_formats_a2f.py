"""Audio2Face blendshape JSON: exact round trips, kept extra keys, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from facts.toolkit.arkit import ARKIT_52
from facts.toolkit.clip import Clip
from facts.toolkit.errors import FormatError
from facts.toolkit.formats import detect_format, read_clip, write_clip


def _doc(frames=3, names=("jawOpen", "mouthClose"), **over):
    doc = {"exportFps": 60, "trackPath": "/World/audio.wav", "numPoses": len(names), "numFrames": frames,
           "facsNames": list(names), "weightMat": [[0.1 * i, 0.5] for i in range(frames)]}
    doc.update(over)
    return doc


def _file(tmp_path, doc):
    p = tmp_path / "a2f.json"
    p.write_text(json.dumps(doc))
    return p


def test_reads_an_export_and_keeps_its_other_keys(tmp_path):
    doc = _doc(joints=["jaw"], rotations=[[[0, 0, 0, 1]]] * 3)
    clip = read_clip(_file(tmp_path, doc))
    assert detect_format(tmp_path / "a2f.json") == "a2f"
    assert clip.fps == 60.0 and clip.names == ("jawOpen", "mouthClose") and clip.n_frames == 3
    assert np.array_equal(clip.values, np.array(doc["weightMat"], np.float32))
    out = json.loads(write_clip(clip, tmp_path / "b.json").read_text())
    assert out["trackPath"] == "/World/audio.wav" and out["joints"] == ["jaw"]
    assert out["numPoses"] == 2 and out["numFrames"] == 3 and out["exportFps"] == 60
    assert np.array_equal(np.array(out["weightMat"], np.float32), clip.values)


@settings(max_examples=30, deadline=None)
@given(data=st.data(), fps=st.sampled_from([24.0, 30.0, 59.94, 60.0, 37.25]))
def test_property_round_trip(tmp_path_factory, data, fps):
    n = data.draw(st.integers(1, 8))
    names = data.draw(st.lists(st.text(st.characters(codec="utf-8", exclude_categories=("Cs", "Cc", "Zs")),
                                       min_size=1, max_size=8), min_size=n, max_size=n, unique=True))
    values = data.draw(arrays(np.float32, st.tuples(st.integers(1, 6), st.just(n)),
                              elements=st.floats(width=32, allow_nan=False, allow_infinity=False)))
    d = tmp_path_factory.mktemp("a2f")
    first = read_clip(write_clip(Clip(values, tuple(names), fps), d / "a.json"))
    assert first.names == tuple(names) and first.fps == fps
    assert np.array_equal(first.values, values)
    second = read_clip(write_clip(first, d / "b.json"))
    assert np.array_equal(second.values, first.values)


def test_writes_arkit_names_from_a_clip(tmp_path):
    clip = Clip(np.zeros((2, 52), np.float32), ARKIT_52, 30.0)
    doc = json.loads(write_clip(clip, tmp_path / "c.json").read_text())
    assert doc["facsNames"] == list(ARKIT_52) and doc["exportFps"] == 30


@pytest.mark.parametrize("over, frame, column, message", [
    ({"weightMat": [[0.1, 0.5], [0.2], [0.3, 0.5]]}, 1, "mouthClose", "ragged"),
    ({"weightMat": [[0.1, 0.5], [0.2, "x"], [0.3, 0.5]]}, 1, "mouthClose", "not a number"),
    ({"weightMat": [[0.1, 0.5], [0.2, 0.5], [float("nan"), 0.5]]}, 2, "jawOpen", "NaN"),
])
def test_bad_weights_name_file_frame_and_column(tmp_path, over, frame, column, message):
    p = _file(tmp_path, _doc(**over))
    with pytest.raises(FormatError, match=message) as e:
        read_clip(p)
    assert e.value.frame == frame and e.value.column == column and str(p) in str(e.value)


def test_bad_documents(tmp_path):
    with pytest.raises(FormatError, match="numFrames says 5"):
        read_clip(_file(tmp_path, _doc(numFrames=5)))
    with pytest.raises(FormatError, match="duplicate") as e:
        read_clip(_file(tmp_path, _doc(facsNames=["a", "a"])))
    assert e.value.column == "a"
    with pytest.raises(FormatError, match="empty column name"):
        read_clip(_file(tmp_path, _doc(facsNames=["a", " "])))
    with pytest.raises(FormatError, match="zero frames"):
        read_clip(_file(tmp_path, _doc(frames=0, weightMat=[])))
    with pytest.raises(FormatError, match="no facsNames"):
        read_clip(_file(tmp_path, {"exportFps": 60, "numPoses": 0, "numFrames": 0, "weightMat": []}))
    p = tmp_path / "broken.json"
    p.write_text('{"exportFps": 60,\n "weightMat": [\n')
    with pytest.raises(FormatError, match="not valid JSON") as e:
        read_clip(p)
    assert e.value.line == 3
