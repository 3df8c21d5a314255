"""The token inventory: bundled vocabulary, user vocabularies, lookups by index."""

from __future__ import annotations

import json

import pytest

from facts.phonemes.inventory import inventory_for_model, is_special, load_inventory
from facts.toolkit.errors import FormatError


def test_default_inventory_has_392_tokens_and_specials():
    inv = load_inventory()
    assert len(inv) == 392
    assert inv.tokens[:4] == ("<pad>", "<s>", "</s>", "<unk>")
    assert inv.blank == 0
    assert inv.specials == frozenset({0, 1, 2, 3})
    assert len(inv.phone_indices()) == 388
    assert len(inv.sha256) == 64


def test_lookalike_tokens_are_distinct_by_code_points():
    inv = load_inventory()
    assert inv.tokens[191] == "u\u0303" and inv.tokens[374] == "\u0169"
    assert inv.index("u\u0303") == 191 and inv.index("\u0169") == 374
    for i in (191, 292, 314, 330, 332, 360):
        assert "\u0303" in inv.tokens[i]


def test_unknown_token_lookup_names_it():
    with pytest.raises(KeyError, match="zz"):
        load_inventory().index("zz")


def test_user_vocab_beside_model_wins(tmp_path):
    (tmp_path / "vocab.json").write_text(json.dumps({"[PAD]": 0, "a": 1, "<unk>": 2, "b": 3}), encoding="utf-8")
    inv = inventory_for_model(tmp_path / "model.onnx")
    assert inv.tokens == ("[PAD]", "a", "<unk>", "b") and inv.blank == 0
    assert inv.specials == frozenset({0, 2})
    assert inv.sha256 != load_inventory().sha256
    assert len(inventory_for_model(tmp_path / "sub" / "m.onnx")) == 392


@pytest.mark.parametrize(
    "content, message",
    [
        ("[1, 2]", "non-empty JSON object"),
        ('{"<pad>": 0, "a": 2}', "1 is missing"),
        ('{"<pad>": 0, "a": 0}', "used twice"),
        ('{"<pad>": 0, "a": "1"}', "not a non-negative integer"),
        ('{"a": 0, "b": 1}', "no CTC blank"),
        ('{"<pad>": 0,', "not valid JSON"),
    ],
)
def test_bad_vocabularies_are_refused(tmp_path, content, message):
    p = tmp_path / "vocab.json"
    p.write_text(content, encoding="utf-8")
    with pytest.raises(FormatError, match=message):
        load_inventory(p)


def test_missing_vocab_file(tmp_path):
    with pytest.raises(FormatError, match="no such vocabulary"):
        load_inventory(tmp_path / "nope.json")


def test_is_special():
    assert all(is_special(t) for t in ("<s>", "</s>", "<unk>", "[UNK]", "|"))
    assert not any(is_special(t) for t in ("a", "??", "1", "ʲ"))
