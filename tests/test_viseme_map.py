"""The 392 -> 16 viseme map: every token, Polly's en-GB table, specials, the checked-in table."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from facts.phonemes import viseme_map
from facts.phonemes.features import BACKNESS, CONSONANTS, HEIGHTS, MANNERS, PLACES, VOWELS, parse_token
from facts.phonemes.inventory import load_inventory
from facts.phonemes.viseme_map import explain, token_viseme, token_visemes, viseme_matrix
from facts.phonemes.visemes import N_VISEMES, VISEMES, viseme_index
from facts.toolkit.errors import FactsError

POLLY = Path(viseme_map.__file__).resolve().parent / "data" / "polly_en_gb.tsv"
# The published table's quirks (see phonemes/data/SOURCES.md): Greek capital theta,
# ASCII length colon, ASCII g.
POLLY_QUIRKS = {"\u0398": "θ", ":": "ː", "g": "ɡ"}


def polly_rows():
    lines = [line for line in POLLY.read_text(encoding="utf-8").splitlines() if not line.startswith("#")]
    rows = list(csv.DictReader(lines, delimiter="\t"))
    return [r for r in rows if r["section"] in ("Consonants", "Vowels")]


def normalise(ipa: str) -> str:
    return "".join(POLLY_QUIRKS.get(c, c) for c in ipa)


def test_every_token_maps():
    tokens = load_inventory().tokens
    ids = token_visemes(tokens)
    assert ids.shape == (392,) and ids.dtype == np.int64
    assert ((ids >= 0) & (ids < N_VISEMES)).all()
    # every viseme class is reachable from the vocabulary
    assert set(ids.tolist()) == set(range(N_VISEMES))


def test_polly_table_is_reproduced():
    rows = polly_rows()
    assert len(rows) == 47  # 27 consonants, 20 vowels
    wrong = [(r["ipa"], r["viseme"], VISEMES[token_viseme(normalise(r["ipa"]))]) for r in rows
             if token_viseme(normalise(r["ipa"])) != viseme_index(r["viseme"])]
    assert wrong == []


def test_polly_quirks_need_normalising():
    assert "\u0398" in {r["ipa"] for r in polly_rows()}
    with pytest.raises(FactsError, match="U\\+0398"):
        token_viseme("\u0398")


def test_specials_are_explicit():
    inv = load_inventory()
    ids = token_visemes(inv.tokens)
    for i in (0, 1, 2, 3):
        assert ids[i] == 0
        assert explain(inv.tokens[i]) == ("sil", "special token")
    assert explain("??")[0] == "sil"
    assert explain("1")[0] == "sil"


@pytest.mark.parametrize(
    "token, viseme",
    [
        ("tʃʲ", "S"), ("ts.h", "S"), ("pf", "f"), ("sx", "s"), ("s̪ː", "s"), ("θ", "T"), ("t[", "t"),
        ("ua5", "a"), ("iou2", "O"), ("uei5", "e"), ("ɪə", "i"), ("əʊ", "@"), ("onɡɜ", "O"),
        ("ɑːɹ", "a"), ("ja", "a"), ("ɯᵝ", "u"), ("ɯ", "i"), ("ä", "a"), ("e̞", "e"), ("dZ", "S"),
        ("N", "k"), ("ʲ", "i"), ("u\u0303", "u"), ("\u0169", "u"), ("n̩", "t"), ("w", "u"), ("ɾ", "t"),
    ],
)
def test_multi_symbol_rules(token, viseme):
    assert VISEMES[token_viseme(token)] == viseme


def test_tone_and_length_are_dropped():
    p = parse_token("iɛɜ")
    assert [s.symbol for s in p.segments] == ["i", "ɛ"] and p.tone == "3"
    assert parse_token("ɜː").segments[0].symbol == "ɜ"  # a leading ɜ is the vowel
    assert "long" in parse_token("u:").segments[0].marks


def test_unknown_symbol_names_token_and_index():
    with pytest.raises(FactsError, match="vocabulary index 1: token 'AA'"):
        token_visemes(["<pad>", "AA"])


def test_matrix_is_one_hot():
    tokens = load_inventory().tokens
    m = viseme_matrix(tokens)
    assert m.shape == (392, 16) and m.dtype == np.float32
    np.testing.assert_array_equal(m.sum(axis=1), 1.0)
    np.testing.assert_array_equal(m.argmax(axis=1), token_visemes(tokens))


def test_checked_in_table_matches_code():
    assert viseme_map.TABLE_PATH.read_text(encoding="utf-8") == viseme_map.render_table(load_inventory().tokens)
    assert viseme_map.main(["--check"]) == 0


def test_feature_tables_use_known_values():
    assert all(c.place in PLACES and c.manner in MANNERS for c in CONSONANTS.values())
    assert all(0 <= v.height < len(HEIGHTS) and v.backness in BACKNESS for v in VOWELS.values())
    assert not set(CONSONANTS) & set(VOWELS)
