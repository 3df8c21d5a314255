"""``row_record``: a manifest row written into another folder reads back as the same take."""

from __future__ import annotations

import tempfile
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from facts.toolkit.manifest import read_manifest, row_record, write_manifest

_name = st.text(alphabet="abcdefghij_-0123456789", min_size=1, max_size=8)
_row = st.fixed_dictionaries(
    {"animation": _name.map(lambda s: f"clips/{s}.csv")},
    optional={
        "audio": _name.map(lambda s: f"../audio/{s}.wav"),
        "split": st.sampled_from(["train", "val", "test"]),
        "offset": st.floats(-5, 5, allow_nan=False).filter(lambda v: v != 0),
        "sentence": st.text(alphabet="abc ,", min_size=1, max_size=12).filter(lambda s: s.strip() == s),
    },
)


@settings(max_examples=25, deadline=None)
@given(st.lists(_row, min_size=1, max_size=4), st.sampled_from(["out", "../elsewhere/deep", "."]))
def test_row_record_round_trips_through_another_folder(rows, where):
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "a" / "b"
        src.mkdir(parents=True)
        written = write_manifest(src / "m.csv", [dict(r, take=f"t{i}", emotion="sad") for i, r in enumerate(rows)])
        first = read_manifest(written)
        dest = (src / where).resolve()
        dest.mkdir(parents=True, exist_ok=True)
        again = read_manifest(write_manifest(dest / "copy.csv", [row_record(r, dest) for r in first.rows]))
        assert again.style_axes == first.style_axes
        for a, b in zip(first.rows, again.rows):
            for col in ("animation", "audio"):
                pa, pb = getattr(a, col), getattr(b, col)
                assert (pa is None) == (pb is None)
                assert pa is None or pa.resolve() == pb.resolve()
            same = ("take", "split", "offset", "sentence", "styles")
            assert {k: getattr(a, k) for k in same} == {k: getattr(b, k) for k in same}


def test_row_record_changes_override_columns(tmp_path):
    row = read_manifest(write_manifest(tmp_path / "m.csv", [{"take": "x", "animation": "x.csv"}])).rows[0]
    record = row_record(row, tmp_path / "out", aligned=tmp_path / "out" / "x.aligned.npz", split="val")
    assert record == {"take": "x", "animation": "../x.csv", "aligned": "x.aligned.npz", "split": "val"}
