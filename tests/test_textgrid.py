"""Praat TextGrid reading and writing: both forms, encodings, errors, round trips."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facts.phonemes.textgrid import (
    Interval,
    Point,
    TextGrid,
    describe,
    format_textgrid,
    parse_textgrid,
    read_textgrid,
    write_textgrid,
)
from facts.toolkit.errors import FactsError, FormatError

LONG = '''File type = "ooTextFile"
Object class = "TextGrid"

xmin = 0 
xmax = 1.5 
tiers? <exists> 
size = 2 
item []: 
    item [1]:
        class = "IntervalTier" 
        name = "phones" 
        xmin = 0 
        xmax = 1.5 
        intervals: size = 3 
        intervals [1]:
            xmin = 0 
            xmax = 0.25 
            text = "" 
        intervals [2]:
            xmin = 0.25 
            xmax = 0.7 
            text = "ʃ" 
        intervals [3]:
            xmin = 0.7 
            xmax = 1.5 
            text = "say ""hi""" 
    item [2]:
        class = "TextTier" 
        name = "beats" 
        xmin = 0 
        xmax = 1.5 
        points: size = 1 
        points [1]:
            number = 0.5 
            mark = "x" 
'''

SHORT = '''File type = "ooTextFile"
Object class = "TextGrid"

0
1.5
<exists>
2
"IntervalTier"
"phones"
0
1.5
3
0
0.25
""
0.25
0.7
"ʃ"
0.7
1.5
"say ""hi"""
"TextTier"
"beats"
0
1.5
1
0.5
"x"
'''

EXPECTED = TextGrid(
    0.0,
    1.5,
    {"phones": [Interval(0.0, 0.25, ""), Interval(0.25, 0.7, "ʃ"), Interval(0.7, 1.5, 'say "hi"')]},
    {"beats": [Point(0.5, "x")]},
)


@pytest.mark.parametrize("text", [LONG, SHORT], ids=["long", "short"])
@pytest.mark.parametrize("encoding", ["utf-8", "utf-8-sig", "utf-16"])
def test_reads_both_forms_and_encodings(tmp_path, text, encoding):
    path = tmp_path / "a.TextGrid"
    path.write_bytes(text.encode(encoding))
    assert read_textgrid(path) == EXPECTED


def test_crlf_and_comments_are_accepted():
    text = SHORT.replace("\n", "\r\n").replace("1.5\r\n<exists>", "1.5 ! end time\r\n<exists>")
    assert parse_textgrid(text) == EXPECTED


def test_multiline_label_counts_lines():
    text = LONG.replace('text = "ʃ"', 'text = "two\nlines"')
    tg = parse_textgrid(text)
    assert tg.tiers["phones"][1].label == "two\nlines"
    bad = text.replace("xmin = 0.7 ", "xmin = zero ")
    with pytest.raises(FormatError) as e:
        parse_textgrid(bad, "b.TextGrid")
    # "xmin = zero" is skipped as a label; the next value, xmax on line 26 (25 plus the
    # label's extra line), is where the expected xmin is missing
    assert str(e.value).startswith("b.TextGrid: line 26: expected an interval's xmin")


@pytest.mark.parametrize(
    "change, line, words",
    [
        (('xmax = 0.25 ', 'xmax = -0.1 '), 16, "before it starts"),
        (('        intervals [2]:\n            xmin = 0.25 ',
          '        intervals [2]:\n            xmin = 0.2 '), 20, "overlaps"),
        (('class = "IntervalTier"', 'class = "Bogus"'), 10, "neither IntervalTier"),
        (('name = "beats"', 'name = "phones"'), 29, "duplicate tier name"),
        (('text = "" ', 'text = 3 '), 18, "expected an interval's text"),
        (('            xmin = 0.25 \n            xmax = 0.7 ',
          '            xmax = 0.25 \n            xmin = 0.7 '), 20, "xmin = ..."),
    ],
)
def test_malformed_input_names_the_line(change, line, words):
    bad = LONG.replace(*change, 1)
    with pytest.raises(FormatError) as e:
        parse_textgrid(bad, "x.TextGrid")
    assert words in str(e.value)
    assert f"x.TextGrid: line {line}:" in str(e.value)


def test_truncated_and_foreign_files(tmp_path):
    with pytest.raises(FormatError, match="ends where"):
        parse_textgrid(LONG[: LONG.index("intervals [3]")])
    with pytest.raises(FormatError, match="unterminated string"):
        parse_textgrid(LONG[: LONG.index('say ""hi') + 3])
    p = tmp_path / "bin.TextGrid"
    p.write_bytes(b"ooBinaryFile\x08TextGrid")
    with pytest.raises(FormatError, match="binary"):
        read_textgrid(p)
    p.write_bytes(b'File type = "ooTextFile"\nObject class = "Pitch 1"\n')
    with pytest.raises(FormatError, match="not TextGrid"):
        read_textgrid(p)
    p.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(FormatError, match="utf-16"):
        read_textgrid(p)
    with pytest.raises(FormatError, match="no such file"):
        read_textgrid(tmp_path / "missing.TextGrid")


def test_writer_fills_gaps_and_refuses_disorder(tmp_path):
    tg = TextGrid(0.0, 2.0, {"phones": [Interval(0.5, 1.0, "a")]})
    back = read_textgrid(write_textgrid(tmp_path / "g.TextGrid", tg))
    assert back.tiers["phones"] == [Interval(0.0, 0.5, ""), Interval(0.5, 1.0, "a"), Interval(1.0, 2.0, "")]
    with pytest.raises(FactsError, match="out of order"):
        format_textgrid(TextGrid(0.0, 1.0, {"p": [Interval(0.5, 0.6, "a"), Interval(0.1, 0.2, "b")]}))
    empty = TextGrid(0.0, 1.0)
    assert read_textgrid(write_textgrid(tmp_path / "e.TextGrid", empty, short=True)) == empty
    assert "no interval tier 'words'" in str(pytest.raises(FactsError, back.tier, "words").value)
    assert describe(back)[1] == "interval tier 'phones': 3 intervals (1 labelled)"


def test_utf16_write(tmp_path):
    path = write_textgrid(tmp_path / "u.TextGrid", EXPECTED, encoding="utf-16")
    assert path.read_bytes()[:2] in (b"\xff\xfe", b"\xfe\xff")
    assert read_textgrid(path) == EXPECTED


labels = st.text(
    alphabet=st.sampled_from(list('abz "\'\\!=[]:ʃʒθðŋɪʊəɛɔæɑɒʌɜːˈˌ̃ɡ\n')), max_size=6
)


@st.composite
def textgrids(draw):
    xmin = draw(st.floats(-5, 5, allow_nan=False))
    tiers: dict[str, list[Interval]] = {}
    end = xmin
    for t in range(draw(st.integers(0, 3))):
        cuts = sorted(draw(st.lists(st.floats(0.001, 10, allow_nan=False), min_size=1, max_size=6, unique=True)))
        times = [xmin] + [xmin + c for c in cuts]
        tiers[f"tier {t} \"{draw(labels)}\""] = [
            Interval(a, b, draw(labels)) for a, b in zip(times[:-1], times[1:])
        ]
        end = max(end, times[-1])
    xmax = end + draw(st.floats(0, 1, allow_nan=False))
    # every tier must tile [xmin, xmax] for an exact round trip
    for name, ivs in tiers.items():
        if ivs[-1].end < xmax:
            ivs.append(Interval(ivs[-1].end, xmax, ""))
    points = {"pts": [Point(xmin + c, draw(labels)) for c in sorted(draw(st.lists(st.floats(0, 1), max_size=3)))]}
    return TextGrid(xmin, xmax, tiers, points if draw(st.booleans()) else {})


@settings(max_examples=60, deadline=None)
@given(tg=textgrids(), short=st.booleans())
def test_round_trip(tmp_path_factory, tg, short):
    path = tmp_path_factory.mktemp("rt") / "rt.TextGrid"
    write_textgrid(path, tg, short=short)
    assert read_textgrid(path) == tg
    assert parse_textgrid(format_textgrid(tg, short=not short)) == tg
