"""Articulatory features of IPA symbols, and a parser for the recogniser's multi-symbol tokens.

Offers :data:`CONSONANTS` (symbol -> :class:`Consonant`: place and manner), :data:`VOWELS`
(symbol -> :class:`Vowel`: height, backness, rounding) and :func:`parse_token`, which splits a
token such as ``tʃʲ``, ``oːɹ``, ``iɛ5`` or ``dZ`` into :class:`Segment` s with the marks that
modify them. :mod:`facts.phonemes.viseme_map` turns these features into visemes.

Parsing rules (documented here because the viseme table depends on them):

- Unicode: a character not in the tables is decomposed (NFD), so precomposed ``ũ`` (U+0169)
  and ``u`` + combining tilde (U+0303) parse alike, and ``ä`` is ``a`` + centralisation.
- espeak-ng ASCII codes: ``S Z N X`` are ``ʃ ʒ ŋ χ``; ASCII ``g`` is ``ɡ``; ``:`` is ``ː``;
  ``[`` after a consonant marks it dental; ``.`` after a consonant marks it retroflex (the
  Mandarin ``s. ts. r.``) and after a vowel is ignored; ``"`` centralises a vowel; ``^`` is an
  espeak variant mark and is ignored; ``h`` right after a plosive or affricate is aspiration.
- Tone: digits ``1``-``5`` are tone numbers and ``ɜ`` anywhere but at the start of a token is
  espeak's rendering of tone 3 (``iɜ``, ``onɡɜ``): both are dropped.
- Length (``ː``, ``ˑ``), nasalisation, voicing, syllabicity, aspiration and secondary
  articulations (``ʲ ʷ ˤ ˠ``) are kept as marks; they do not change place, manner or height.
- Lowering/raising diacritics (U+031E, U+031D) move a vowel one height step; ``ᵝ`` (lip
  compression, Japanese ``ɯᵝ``) and ``ʷ`` on a vowel make it rounded.
- A token made of a modifier letter alone (``ʲ``) stands for the glide it denotes (``j``).

:func:`parse_token` raises :class:`~facts.toolkit.errors.FactsError` naming the token and the
character it cannot interpret.
"""

from __future__ import annotations

import unicodedata
from dataclasses import dataclass, field

from facts.toolkit.errors import FactsError

PLACES = (
    "bilabial", "labiodental", "dental", "alveolar", "postalveolar", "retroflex",
    "alveolopalatal", "palatal", "labial-palatal", "velar", "labial-velar", "uvular",
    "pharyngeal", "glottal",
)
MANNERS = (
    "plosive", "nasal", "trill", "tap", "fricative", "lateral-fricative", "approximant",
    "lateral-approximant",
)
#: Vowel heights, close (0) to open (6).
HEIGHTS = ("close", "near-close", "close-mid", "mid", "open-mid", "near-open", "open")
BACKNESS = ("front", "near-front", "central", "near-back", "back")


@dataclass(frozen=True)
class Consonant:
    """A consonant's place and manner of articulation."""

    place: str
    manner: str
    sibilant: bool = False


@dataclass(frozen=True)
class Vowel:
    """A vowel's height (index into :data:`HEIGHTS`), backness and lip rounding."""

    height: int
    backness: str
    rounded: bool
    rhotic: bool = False


_SIBILANT_PLACES = ("alveolar", "postalveolar", "retroflex", "alveolopalatal")


def _c(place: str, manner: str) -> Consonant:
    # Sibilance is a property of the base symbol: a dental s̪ still hisses.
    return Consonant(place, manner, manner == "fricative" and place in _SIBILANT_PLACES)


def _v(height: str, backness: str, rounded: bool, rhotic: bool = False) -> Vowel:
    return Vowel(HEIGHTS.index(height), backness, rounded, rhotic)


CONSONANTS: dict[str, Consonant] = {
    # plosives
    "p": _c("bilabial", "plosive"), "b": _c("bilabial", "plosive"),
    "t": _c("alveolar", "plosive"), "d": _c("alveolar", "plosive"),
    "ʈ": _c("retroflex", "plosive"), "ɖ": _c("retroflex", "plosive"),
    "c": _c("palatal", "plosive"), "ɟ": _c("palatal", "plosive"),
    "k": _c("velar", "plosive"), "ɡ": _c("velar", "plosive"),
    "q": _c("uvular", "plosive"), "ɢ": _c("uvular", "plosive"),
    "ʔ": _c("glottal", "plosive"),
    # nasals
    "m": _c("bilabial", "nasal"), "ɱ": _c("labiodental", "nasal"), "n": _c("alveolar", "nasal"),
    "ɳ": _c("retroflex", "nasal"), "ɲ": _c("palatal", "nasal"), "ŋ": _c("velar", "nasal"),
    "ɴ": _c("uvular", "nasal"),
    # trills and taps
    "ʙ": _c("bilabial", "trill"), "r": _c("alveolar", "trill"), "ʀ": _c("uvular", "trill"),
    "ɾ": _c("alveolar", "tap"), "ɽ": _c("retroflex", "tap"), "ⱱ": _c("labiodental", "tap"),
    # fricatives
    "ɸ": _c("bilabial", "fricative"), "β": _c("bilabial", "fricative"),
    "f": _c("labiodental", "fricative"), "v": _c("labiodental", "fricative"),
    "θ": _c("dental", "fricative"), "ð": _c("dental", "fricative"),
    "s": _c("alveolar", "fricative"), "z": _c("alveolar", "fricative"),
    "ʃ": _c("postalveolar", "fricative"), "ʒ": _c("postalveolar", "fricative"),
    "ʂ": _c("retroflex", "fricative"), "ʐ": _c("retroflex", "fricative"),
    "ɕ": _c("alveolopalatal", "fricative"), "ʑ": _c("alveolopalatal", "fricative"),
    "ç": _c("palatal", "fricative"), "ʝ": _c("palatal", "fricative"),
    "x": _c("velar", "fricative"), "ɣ": _c("velar", "fricative"),
    "χ": _c("uvular", "fricative"), "ʁ": _c("uvular", "fricative"),
    "ħ": _c("pharyngeal", "fricative"), "ʕ": _c("pharyngeal", "fricative"),
    "h": _c("glottal", "fricative"), "ɦ": _c("glottal", "fricative"),
    "ɧ": _c("postalveolar", "fricative"),
    "ɬ": _c("alveolar", "lateral-fricative"), "ɮ": _c("alveolar", "lateral-fricative"),
    # approximants
    "ʋ": _c("labiodental", "approximant"), "ɹ": _c("alveolar", "approximant"),
    "ɻ": _c("retroflex", "approximant"), "j": _c("palatal", "approximant"),
    "ɰ": _c("velar", "approximant"), "w": _c("labial-velar", "approximant"),
    "ʍ": _c("labial-velar", "approximant"), "ɥ": _c("labial-palatal", "approximant"),
    "l": _c("alveolar", "lateral-approximant"), "ɫ": _c("alveolar", "lateral-approximant"),
    "ɭ": _c("retroflex", "lateral-approximant"), "ʎ": _c("palatal", "lateral-approximant"),
    "ʟ": _c("velar", "lateral-approximant"),
}

VOWELS: dict[str, Vowel] = {
    "i": _v("close", "front", False), "y": _v("close", "front", True),
    "ɨ": _v("close", "central", False), "ʉ": _v("close", "central", True),
    "ɯ": _v("close", "back", False), "u": _v("close", "back", True),
    "ɪ": _v("near-close", "near-front", False), "ʏ": _v("near-close", "near-front", True),
    "ᵻ": _v("near-close", "central", False), "ʊ": _v("near-close", "near-back", True),
    "e": _v("close-mid", "front", False), "ø": _v("close-mid", "front", True),
    "ɘ": _v("close-mid", "central", False), "ɵ": _v("close-mid", "central", True),
    "ɤ": _v("close-mid", "back", False), "o": _v("close-mid", "back", True),
    "ə": _v("mid", "central", False), "ɚ": _v("mid", "central", False, rhotic=True),
    "ɛ": _v("open-mid", "front", False), "œ": _v("open-mid", "front", True),
    "ɜ": _v("open-mid", "central", False), "ɝ": _v("open-mid", "central", False, rhotic=True),
    "ɞ": _v("open-mid", "central", True),
    "ʌ": _v("open-mid", "back", False), "ɔ": _v("open-mid", "back", True),
    "æ": _v("near-open", "front", False), "ɐ": _v("near-open", "central", False),
    "a": _v("open", "front", False), "ɶ": _v("open", "front", True),
    "ɑ": _v("open", "back", False), "ɒ": _v("open", "back", True),
}

#: espeak-ng / X-SAMPA ASCII codes that stand for one IPA base symbol.
ASCII_ALIASES: dict[str, str] = {"S": "ʃ", "Z": "ʒ", "N": "ŋ", "X": "χ", "g": "ɡ"}
#: A token made only of this modifier letter denotes the glide or consonant it marks.
BARE_MODIFIER: dict[str, str] = {"ʲ": "j", "ʷ": "w", "ʰ": "h"}

LENGTH = {"ː", "ˑ", ":"}
TONE_DIGITS = set("12345")
TONE3 = "ɜ"
TIE = {"\u0361", "\u035c"}
# Marks that change nothing a viseme depends on (kept only to explain the parse).
NEUTRAL_MARKS = {
    "\u0303": "nasal", "\u0329": "syllabic", "\u030d": "syllabic", "\u030a": "voiceless",
    "\u0325": "voiceless", "\u032c": "voiced", "\u0330": "creaky", "\u0324": "breathy",
    "\u032f": "non-syllabic", "\u031a": "unreleased", "\u0339": "more-rounded",
    "\u031c": "less-rounded", "\u031f": "advanced", "\u0320": "retracted",
    "\u0318": "atr", "\u0319": "rtr", "\u033a": "apical", "\u033b": "laminal",
    "\u033c": "linguolabial", "\u0334": "velarised", "\u02b2": "palatalised",
    "\u02b7": "labialised", "\u02e4": "pharyngealised", "\u02e0": "velarised",
    "\u02b0": "aspirated", "\u207f": "nasal-release", "\u02e1": "lateral-release",
    "\u02de": "rhotic", "^": "espeak-variant",
}
LOWER, RAISE, CENTRALISE, DENTAL = "\u031e", "\u031d", "\u0308", "\u032a"
COMPRESSED = "\u1d5d"


@dataclass
class Segment:
    """One base symbol of a token, its features and the marks attached to it."""

    symbol: str
    features: Consonant | Vowel
    marks: list[str] = field(default_factory=list)
    affricate_with_next: bool = False

    @property
    def is_vowel(self) -> bool:
        """Whether this segment is a vowel."""
        return isinstance(self.features, Vowel)


@dataclass
class ParsedToken:
    """The segments of a token and what was dropped (tone, ignored marks)."""

    token: str
    segments: list[Segment]
    tone: str | None = None

    @property
    def vowels(self) -> list[Segment]:
        """The vowel segments, in order."""
        return [s for s in self.segments if s.is_vowel]


def _features(symbol: str) -> Consonant | Vowel | None:
    symbol = ASCII_ALIASES.get(symbol, symbol)
    return CONSONANTS.get(symbol) or VOWELS.get(symbol)


def _expand(token: str) -> list[str]:
    """Characters of ``token``, with unknown precomposed characters decomposed."""
    out: list[str] = []
    for ch in token:
        if _features(ch) is not None or ch in NEUTRAL_MARKS or ch in LENGTH or ch in TIE:
            out.append(ch)
        else:
            out.extend(unicodedata.normalize("NFD", ch))
    return out


def _apply_mark(seg: Segment, mark: str) -> None:
    f = seg.features
    if isinstance(f, Vowel):
        if mark == LOWER:
            f = Vowel(min(f.height + 1, len(HEIGHTS) - 1), f.backness, f.rounded, f.rhotic)
        elif mark == RAISE:
            f = Vowel(max(f.height - 1, 0), f.backness, f.rounded, f.rhotic)
        elif mark in (CENTRALISE, '"'):
            f = Vowel(f.height, "central", f.rounded, f.rhotic)
        elif mark in (COMPRESSED, "\u02b7"):
            f = Vowel(f.height, f.backness, True, f.rhotic)
        elif mark == "\u02de":
            f = Vowel(f.height, f.backness, f.rounded, True)
    else:
        if mark in (DENTAL, "["):
            f = Consonant("dental", f.manner, f.sibilant)
        elif mark == ".":
            f = Consonant("retroflex", f.manner, f.sibilant)
    seg.features = f
    seg.marks.append(mark)


def parse_token(token: str) -> ParsedToken:
    """Split ``token`` into segments with features; see the module docstring for the rules."""
    if token in BARE_MODIFIER:
        token = BARE_MODIFIER[token]
    chars = _expand(token)
    segments: list[Segment] = []
    tone: str | None = None
    tie_pending = False
    for pos, ch in enumerate(chars):
        prev = segments[-1] if segments else None
        if ch in TONE_DIGITS or (ch == TONE3 and pos > 0):
            tone = "3" if ch == TONE3 else ch
            continue
        if ch == "h" and prev is not None and not prev.is_vowel and prev.features.manner == "plosive":
            prev.marks.append("aspirated")
            continue
        if ch == "h" and prev is not None and len(segments) >= 2 and segments[-2].affricate_with_next:
            prev.marks.append("aspirated")  # tsh, tɕh: an aspirated affricate
            continue
        feats = _features(ch)
        if feats is not None:
            seg = Segment(ASCII_ALIASES.get(ch, ch), feats)
            if prev is not None and not prev.is_vowel and not seg.is_vowel:
                if tie_pending or (prev.features.manner == "plosive"
                                   and feats.manner in ("fricative", "lateral-fricative")):
                    prev.affricate_with_next = True
            tie_pending = False
            segments.append(seg)
            continue
        if prev is None:
            raise FactsError(f"token {token!r}: cannot interpret {ch!r} (U+{ord(ch):04X}) at its start")
        if ch in TIE:
            tie_pending = True
        elif ch in LENGTH:
            prev.marks.append("long")
        elif ch == "." and prev.is_vowel:
            prev.marks.append("espeak-dot")
        elif ch in (LOWER, RAISE, CENTRALISE, DENTAL, COMPRESSED, '"', "[", ".") or ch in NEUTRAL_MARKS:
            _apply_mark(prev, ch)
        else:
            raise FactsError(f"token {token!r}: cannot interpret {ch!r} (U+{ord(ch):04X})")
    return ParsedToken(token=token, segments=segments, tone=tone)
