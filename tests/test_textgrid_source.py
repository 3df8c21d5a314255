"""TextGrid phones (ARPAbet or IPA, long/short form, UTF-8/UTF-16) -> timed inventory tokens."""

from __future__ import annotations

import pytest

from facts.phonemes.inventory import load_inventory
from facts.phonemes.phone_intervals import token_lookup
from facts.phonemes.sources.textgrid_source import intervals_from_textgrid, ipa_token
from facts.phonemes.textgrid import Interval, TextGrid, write_textgrid
from facts.toolkit.errors import FormatError

INV = load_inventory()
IDX = token_lookup(INV)

# "the cat sat" as MFA's english_us_arpa model writes it, with its silence labels.
ARPA = [("", 0.0, 0.12), ("DH", 0.12, 0.16), ("AH0", 0.16, 0.2), ("K", 0.2, 0.28), ("AE1", 0.28, 0.4),
        ("T", 0.4, 0.45), ("sp", 0.45, 0.5), ("S", 0.5, 0.6), ("AE1", 0.6, 0.7), ("T", 0.7, 0.8), ("sil", 0.8, 1.0)]
ARPA_IPA = [None, "ð", "ə", "k", "æ", "t", None, "s", "æ", "t", None]


def _grid(tiers: dict[str, list[tuple[str, float, float]]], xmax: float = 1.0) -> TextGrid:
    return TextGrid(0.0, xmax, {name: [Interval(a, b, lab) for lab, a, b in ivs] for name, ivs in tiers.items()})


@pytest.mark.parametrize("short", [False, True])
@pytest.mark.parametrize("encoding", ["utf-8", "utf-16"])
def test_arpabet_tier_in_every_text_form(tmp_path, short, encoding):
    words = [("", 0.0, 0.12), ("the", 0.12, 0.2), ("cat", 0.2, 0.45), ("sat", 0.5, 0.8)]
    path = write_textgrid(tmp_path / "take.TextGrid", _grid({"words": words, "phones": ARPA}), short=short,
                          encoding=encoding)
    ivs = intervals_from_textgrid(path, inventory=INV)
    assert [(iv.start, iv.end, iv.label) for iv in ivs] == [(a, b, lab) for lab, a, b in ARPA]
    assert [iv.token for iv in ivs] == [None if t is None else IDX[t] for t in ARPA_IPA]


def test_handwritten_mfa_long_form(tmp_path):
    # Written by hand (not by write_textgrid), as MFA 2.x writes it, including a UTF-8 IPA label.
    text = """File type = "ooTextFile"
Object class = "TextGrid"

xmin = 0
xmax = 0.5
tiers? <exists>
size = 1
item []:
    item [1]:
        class = "IntervalTier"
        name = "phones"
        xmin = 0
        xmax = 0.5
        intervals: size = 3
        intervals [1]:
            xmin = 0
            xmax = 0.1
            text = ""
        intervals [2]:
            xmin = 0.1
            xmax = 0.3
            text = "aj"
        intervals [3]:
            xmin = 0.3
            xmax = 0.5
            text = "tʰ"
"""
    path = tmp_path / "mfa.TextGrid"
    path.write_text(text, encoding="utf-8")
    ivs = intervals_from_textgrid(path)
    assert [iv.token for iv in ivs] == [None, IDX["aɪ"], IDX["tʰ"]]


def test_ipa_tier_with_mfa_spellings(tmp_path):
    labels = ["spn", "ð", "ə", "kʰ", "æ", "ɾ", "ɚ", "ow", "d͡ʒ", "i:", "ɫ̩", "<eps>", "SIL"]
    expect = [None, "ð", "ə", "kʰ", "æ", "ɾ", "ɚ", "oʊ", "dʒ", "i:", "ɫ", None, None]
    tier = [(lab, i * 0.1, (i + 1) * 0.1) for i, lab in enumerate(labels)]
    path = write_textgrid(tmp_path / "ipa.TextGrid", _grid({"phones": tier}, xmax=1.3))
    assert [iv.token for iv in intervals_from_textgrid(path)] == [None if t is None else IDX[t] for t in expect]


def test_alphabet_is_chosen_per_tier(tmp_path):
    # Upper case R/Y are ARPAbet (ɹ, j); lower-case r/y in an IPA tier are the trill and the vowel.
    arpa = write_textgrid(tmp_path / "a.TextGrid", _grid({"phones": [("R", 0, 0.5), ("Y", 0.5, 1)]}))
    ipa = write_textgrid(tmp_path / "b.TextGrid", _grid({"phones": [("r", 0, 0.5), ("y", 0.5, 1)]}))
    assert [iv.token for iv in intervals_from_textgrid(arpa)] == [IDX["ɹ"], IDX["j"]]
    assert [iv.token for iv in intervals_from_textgrid(ipa)] == [IDX["r"], IDX["y"]]


def test_unknown_labels_are_listed_together_with_counts(tmp_path):
    tier = ARPA + [("AHH", 1.0, 1.1), ("XQ1", 1.1, 1.2), ("AHH", 1.2, 1.3)]
    path = write_textgrid(tmp_path / "bad.TextGrid", _grid({"phones": tier}, xmax=1.3))
    with pytest.raises(FormatError) as err:
        intervals_from_textgrid(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: tier 'phones' (read as ARPAbet): unknown phone labels")
    assert msg.count("'AHH' (2), 'XQ1' (1);") == 1


def test_missing_tier_lists_the_tiers_present(tmp_path):
    path = write_textgrid(tmp_path / "t.TextGrid", _grid({"words": [("cat", 0, 1)], "phonemes": ARPA}))
    with pytest.raises(FormatError, match=r"no interval tier 'phones' \(interval tiers: 'words', 'phonemes'\)"):
        intervals_from_textgrid(path)
    assert len(intervals_from_textgrid(path, tier="phonemes")) == len(ARPA)


def test_tier_found_ignoring_case_and_mfa_speaker_prefix(tmp_path):
    one = write_textgrid(tmp_path / "a.TextGrid", _grid({"Phones": ARPA}))
    spk = write_textgrid(tmp_path / "b.TextGrid", _grid({"alice - words": [("x", 0, 1)], "alice - phones": ARPA}))
    two = write_textgrid(tmp_path / "c.TextGrid", _grid({"alice - phones": ARPA, "bob - phones": ARPA}))
    assert len(intervals_from_textgrid(one)) == len(ARPA)
    assert len(intervals_from_textgrid(spk)) == len(ARPA)
    with pytest.raises(FormatError, match="alice - phones"):
        intervals_from_textgrid(two)


def test_ipa_lookup_fallbacks():
    assert ipa_token("ɝ", IDX) == IDX["ɜː"]
    assert ipa_token("d̪", IDX) == IDX["d"]
    assert ipa_token("ɒː", IDX) == IDX["ɒ"]
    assert ipa_token("Θ", IDX) == IDX["θ"]
    assert ipa_token("ʘ", IDX) is None


def test_lower_case_arpabet_and_unknown_ipa(tmp_path):
    lower = write_textgrid(tmp_path / "l.TextGrid", _grid({"phones": [("dh", 0, 0.5), ("ah0", 0.5, 1)]}))
    assert [iv.token for iv in intervals_from_textgrid(lower)] == [IDX["ð"], IDX["ə"]]
    bad = write_textgrid(tmp_path / "b.TextGrid", _grid({"phones": [("ə", 0, 0.3), ("ʘ", 0.3, 0.6), ("ǂ", 0.6, 1)]}))
    with pytest.raises(FormatError,
                       match=r"\(read as IPA\): unknown phone labels, with their counts: 'ǂ' \(1\), 'ʘ' \(1\);"):
        intervals_from_textgrid(bad)
