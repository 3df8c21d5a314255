"""Phones from a Praat TextGrid (e.g. the Montreal Forced Aligner's output) as timed tokens.

Offers :func:`intervals_from_textgrid`, :func:`ipa_token` and :data:`SILENCE_LABELS`.

The phones tier may be written in ARPAbet (MFA's ``english_us_arpa`` models; stress digits
such as ``AH0`` and ``IY1`` allowed; see :mod:`facts.phonemes.arpabet`) or in IPA (tokens
of the recogniser's inventory, or the spellings MFA's IPA models use). A tier is read in one
alphabet, whichever leaves fewer labels unknown; on a tie it is ARPAbet when some label has
an upper-case ASCII letter (``R`` and ``Y`` mean different phones in the two alphabets).

IPA labels are matched, in this order, as: the label itself; its NFC and NFD forms; with
ASCII stand-ins fixed (``:`` for ``ː``, ``g`` for ``ɡ``, tie bars and stress marks
dropped); MFA's diphthong spellings (``aj`` ``aw`` ``ej`` ``ow`` ``ɔj`` ``əw``) and a few
other aliases; and last with secondary articulations dropped one kind at a time
(aspiration and palatalisation marks, then combining diacritics, then length), which keeps
each phone's mouth shape. Empty labels and ``sil``, ``sp``, ``spn``, ``<eps>`` (any case)
are silence.

Raises :class:`~facts.toolkit.errors.FormatError` for a missing tier (listing the tiers the
file has) and for unknown labels (all of them at once, with counts and the tier's name);
reading errors come from :func:`facts.phonemes.textgrid.read_textgrid`.
"""

from __future__ import annotations

import os
import re
import unicodedata
from collections import Counter
from collections.abc import Callable, Mapping, Sequence

from facts.toolkit.errors import FormatError

from ..arpabet import arpabet_to_ipa
from ..inventory import Inventory, load_inventory
from ..phone_intervals import PhoneInterval, token_lookup
from ..textgrid import Interval, TextGrid, read_textgrid

#: Labels that mean "no phone here" (compared lower-cased, after trimming).
SILENCE_LABELS: frozenset[str] = frozenset({"", "sil", "sp", "spn", "<eps>"})

_ALIASES: Mapping[str, str] = {
    "aj": "aɪ",
    "aw": "aʊ",
    "ej": "eɪ",
    "ow": "oʊ",
    "ɔj": "ɔɪ",
    "əw": "əʊ",
    "ɝ": "ɜː",
    "ɝː": "ɜː",
    "ɱ": "m",
    "Θ": "θ",  # Greek capital theta, as Amazon Polly's table writes the dental fricative
}
_ASCII_FIXES = ((":", "ː"), ("g", "ɡ"), ("\u0361", ""), ("\u035c", ""), ("ˈ", ""), ("ˌ", ""))
_SECONDARY = re.compile("[ʰʷʲˠˤ]")
_LENGTH = re.compile("[ːˑ]")


def _strip_combining(s: str) -> str:
    return unicodedata.normalize(
        "NFC", "".join(c for c in unicodedata.normalize("NFD", s) if not unicodedata.combining(c))
    )


def _ipa_candidates(label: str) -> list[str]:
    fixed = label
    for old, new in _ASCII_FIXES:
        fixed = fixed.replace(old, new)
    fixed = unicodedata.normalize("NFC", fixed)
    out = [label, unicodedata.normalize("NFC", label), unicodedata.normalize("NFD", label), fixed]
    if fixed in _ALIASES:
        out.append(_ALIASES[fixed])
    bare = _SECONDARY.sub("", fixed)
    out.append(bare)
    bare = _strip_combining(bare)
    out.append(bare)
    out.append(_ALIASES.get(bare, bare))
    out.append(_LENGTH.sub("", bare))
    return out


def ipa_token(label: str, index: Mapping[str, int]) -> int | None:
    """The inventory index for an IPA phone label (see the module notes); None if none fits."""
    label = label.strip()
    for cand in _ipa_candidates(label):
        if cand and cand in index:
            return index[cand]
    return None


def _arpabet_token(label: str, index: Mapping[str, int]) -> int | None:
    ipa = arpabet_to_ipa(label)
    return None if ipa is None else index.get(ipa)


def _find_tier(path: str | os.PathLike[str], tg: TextGrid, tier: str) -> tuple[str, list[Interval]]:
    """The tier named ``tier``: exactly, else the one match ignoring case, else MFA's
    multi-speaker ``"<speaker> - phones"`` when one speaker has it."""
    if tier in tg.tiers:
        return tier, tg.tiers[tier]
    for match in (
        lambda n: n.casefold() == tier.casefold(),
        lambda n: n.casefold().endswith(" - " + tier.casefold()),
    ):
        hits = [n for n in tg.tiers if match(n)]
        if len(hits) == 1:
            return hits[0], tg.tiers[hits[0]]
    have = ", ".join(repr(n) for n in tg.tiers) or "none"
    extra = f"; point tiers: {', '.join(repr(n) for n in tg.point_tiers)}" if tg.point_tiers else ""
    raise FormatError(path, f"no interval tier {tier!r} (interval tiers: {have}{extra}); choose one with --tier")


_Lookup = Callable[[str, Mapping[str, int]], "int | None"]


def _unknown(labels: Counter[str], lookup: _Lookup, index: Mapping[str, int]) -> Counter[str]:
    return Counter({lab: n for lab, n in labels.items() if lookup(lab, index) is None})


def _fmt_unknown(unknown: Counter[str]) -> str:
    return ", ".join(f"{lab!r} ({n})" for lab, n in sorted(unknown.items(), key=lambda kv: (-kv[1], kv[0])))


def labels_to_intervals(
    intervals: Sequence[Interval], index: Mapping[str, int], where: str, path: str | os.PathLike[str] | None = None
) -> list[PhoneInterval]:
    """Map one tier's labelled intervals to :class:`PhoneInterval` (see the module notes).

    ``where`` names the tier in the error that lists unknown labels.
    """
    labels = Counter(iv.label.strip() for iv in intervals if iv.label.strip().lower() not in SILENCE_LABELS)
    unknown_arpa = _unknown(labels, _arpabet_token, index)
    unknown_ipa = _unknown(labels, ipa_token, index)
    has_upper = any(re.search("[A-Z]", lab) for lab in labels)
    arpa = len(unknown_arpa) < len(unknown_ipa) or (len(unknown_arpa) == len(unknown_ipa) and has_upper)
    lookup, unknown = (_arpabet_token, unknown_arpa) if arpa else (ipa_token, unknown_ipa)
    if unknown:
        alphabet = "ARPAbet" if arpa else "IPA"
        raise FormatError(
            path,
            f"tier {where!r} (read as {alphabet}): unknown phone labels, with their counts: "
            f"{_fmt_unknown(unknown)}; silence is '', sil, sp, spn or <eps>",
        )
    out = []
    for iv in intervals:
        lab = iv.label.strip()
        token = None if lab.lower() in SILENCE_LABELS else lookup(lab, index)
        out.append(PhoneInterval(float(iv.start), float(iv.end), token, iv.label))
    return out


def intervals_from_textgrid(
    path: str | os.PathLike[str], tier: str = "phones", inventory: Inventory | None = None
) -> list[PhoneInterval]:
    """The timed phones of ``tier`` in the TextGrid at ``path``, as inventory tokens.

    ``inventory`` defaults to :func:`facts.phonemes.inventory.load_inventory` ().
    """
    tg = read_textgrid(path)
    name, intervals = _find_tier(path, tg, tier)
    index = token_lookup(inventory if inventory is not None else load_inventory())
    return labels_to_intervals(intervals, index, name, path)
