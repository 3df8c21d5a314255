"""User-facing errors: one line naming file, position and column; they survive pickling."""

from __future__ import annotations

import pickle

from facts.toolkit.errors import FormatError, MissingDependencyError, SchemaVersionError


def test_format_error_message_and_pickle() -> None:
    e = FormatError("take.csv", "not a number", line=12, column="jawOpen")
    assert str(e) == "take.csv: line 12, column 'jawOpen': not a number"
    back = pickle.loads(pickle.dumps(e))
    assert str(back) == str(e) and (back.line, back.column, back.reason) == (12, "jawOpen", "not a number")


def test_other_errors_pickle() -> None:
    for e in (SchemaVersionError("d/meta.json", "facts.dataset", 9, (1,)),
              MissingDependencyError("soundfile", "reading FLAC", extra="audio")):
        assert str(pickle.loads(pickle.dumps(e))) == str(e)
    assert "known: 1" in str(SchemaVersionError("x", "s", 9, (1,)))
