"""docs/training.md's table of settings lists exactly the keys of train/config.py, with their defaults.

The keys come from the configuration dataclasses themselves (every field of ``TrainConfig``,
and ``section.field`` for each nested dataclass), so a key added, removed or given another
default in the code fails here until the table says so.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
import typing
from typing import Any

from conftest import ROOT

from facts.train.config import TrainConfig

ROW = re.compile(r"^\| `([a-z_][a-z0-9_.]*)` \| `([^`]*)` \|")


def _defaults(cls: type, prefix: str = "") -> dict[str, Any]:
    """Every setting of a config dataclass (dotted keys) and its default value."""
    out: dict[str, Any] = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            out.update(_defaults(hints[f.name], f"{prefix}{f.name}."))
        elif f.default is not dataclasses.MISSING:
            out[prefix + f.name] = f.default
        else:
            out[prefix + f.name] = f.default_factory()
    return out


def _documented() -> dict[str, str]:
    text = (ROOT / "docs" / "training.md").read_text(encoding="utf-8")
    section = text.split("\n## Every setting\n", 1)[1].split("\n## ", 1)[0]
    rows: dict[str, str] = {}
    for line in section.splitlines():
        m = ROW.match(line)
        if m:
            assert m.group(1) not in rows, f"docs/training.md lists {m.group(1)} twice"
            rows[m.group(1)] = m.group(2)
    return rows


def test_the_table_is_read() -> None:
    assert len(_documented()) > 40


def test_every_key_is_documented_and_no_other() -> None:
    code, doc = set(_defaults(TrainConfig)), set(_documented())
    assert code == doc, f"missing from docs/training.md: {sorted(code - doc)}; not in the code: {sorted(doc - code)}"


def test_documented_defaults_are_the_code_defaults() -> None:
    code = _defaults(TrainConfig)
    wrong = []
    for key, cell in _documented().items():
        if key not in code:
            continue
        value = tomllib.loads(f"v = {cell}")["v"]
        want = code[key]
        if value != want or isinstance(want, bool) != isinstance(value, bool):
            wrong.append(f"{key}: docs say {cell}, the code's default is {want!r}")
    assert not wrong, "\n".join(wrong)


def test_defaults_are_read_from_the_dataclasses() -> None:
    d = _defaults(TrainConfig)
    assert d["net.hidden"] == 256 and d["optim.lr"] == 1e-4 and d["loss.viseme_weights"] == {}
