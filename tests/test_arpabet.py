"""ARPAbet -> inventory tokens: complete for CMUdict's 39 phones, stress-aware, all in the inventory."""

from __future__ import annotations

from pathlib import Path

import pytest

from facts.phonemes.arpabet import (
    CORE_IPA,
    CORE_PHONES,
    EXTRA_IPA,
    UNSTRESSED_IPA,
    arpabet_to_ipa,
    parse_arpabet,
    strip_stress,
)
from facts.phonemes.inventory import load_inventory
from facts.phonemes.viseme_map import token_visemes
from facts.phonemes.visemes import VISEMES

# CMUdict's phone set as its documentation lists it (15 vowels, 24 consonants).
CMUDICT_39 = (
    "AA AE AH AO AW AY EH ER EY IH IY OW OY UH UW "
    "B CH D DH F G HH JH K L M N NG P R S SH T TH V W Y Z ZH"
).split()


def test_core_table_is_exactly_cmudicts_39_phones():
    assert len(CORE_PHONES) == 39
    assert sorted(CORE_PHONES) == sorted(CMUDICT_39)


def test_every_mapped_token_is_in_the_default_inventory():
    inv = load_inventory()
    for table in (CORE_IPA, EXTRA_IPA, UNSTRESSED_IPA):
        for phone, ipa in table.items():
            # Inventory.index compares exact code points, so a look-alike would fail here.
            assert inv.tokens[inv.index(ipa)] == ipa, phone


def test_pocketsphinx_dictionary_uses_only_core_phones():
    ps = pytest.importorskip("pocketsphinx")
    path = Path(ps.get_model_path()) / "en-us" / "cmudict-en-us.dict"
    used: set[str] = set()
    with open(path, encoding="utf-8") as f:
        for line in f:
            used.update(line.split()[1:])
    assert used == set(CORE_PHONES)


@pytest.mark.parametrize(
    ("label", "ipa"),
    [
        ("AH0", "ə"),
        ("AH1", "ʌ"),
        ("AH2", "ʌ"),
        ("AH", "ʌ"),
        ("ER0", "ɚ"),
        ("ER1", "ɜː"),
        ("IY1", "iː"),
        ("iy0", "iː"),
        ("aa2", "ɑː"),
        ("HH", "h"),
        ("Y", "j"),
        ("R", "ɹ"),
        ("AX", "ə"),
        ("DX", "ɾ"),
        ("BCL", "b"),
        (" T ", "t"),
    ],
)
def test_labels_map_with_stress(label, ipa):
    assert arpabet_to_ipa(label) == ipa


@pytest.mark.parametrize("label", ["", "AH3", "XX", "A H", "ə", "AH01", "sil", "1"])
def test_non_arpabet_labels_give_none(label):
    assert arpabet_to_ipa(label) is None
    assert parse_arpabet(label) is None


def test_parse_reports_phone_and_stress():
    assert parse_arpabet("ow1") == ("OW", 1)
    assert parse_arpabet("NG") == ("NG", None)


def test_visemes_of_lip_phones():
    inv = load_inventory()
    vis = token_visemes(inv.tokens)

    def viseme(label: str) -> str:
        return VISEMES[vis[inv.index(arpabet_to_ipa(label))]]

    assert {viseme(p) for p in ("P", "B", "M")} == {"p"}
    assert {viseme(p) for p in ("F", "V")} == {"f"}
    assert viseme("W") == "u"
    assert viseme("AA1") == "a"


def test_strip_stress():
    assert strip_stress("k ae1 t0") == "K AE T"
    assert strip_stress("  F AH0 N  ") == "F AH N"
