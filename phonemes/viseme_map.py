"""The token -> viseme map: every recogniser token to one of the paper's 16 visemes.

The map is derived from articulatory features (:mod:`facts.phonemes.features`), not listed by
hand, so every token of any language gets a viseme by the same rules, and it reproduces Amazon
Polly's en-GB table (the map the paper cites). ``data/viseme_map.tsv`` is the readable table
this module generates (``python -m facts.phonemes.viseme_map --write``; ``--check`` verifies
it); a test keeps the two equal.

Rules, single symbols:

- vowels by rounding and height: rounded close/near-close -> ``u``, other rounded -> ``O``;
  unrounded close/near-close -> ``i``; unrounded close-mid or mid: front -> ``e``, central or
  back -> ``@``; unrounded open-mid -> ``E``; unrounded near-open/open -> ``a``;
- consonants by place, then manner: bilabial -> ``p``; labiodental -> ``f``; dental
  fricatives -> ``T``, other dentals -> ``t``; sibilant fricatives (a property of the base
  symbol, so dental ``s̪`` stays one): alveolar or dental -> ``s``,
  postalveolar, retroflex and alveolo-palatal -> ``S``; coronal trills and central
  approximants (``r ɹ ɻ``) -> ``r``; other coronals (stops, nasals, taps, laterals) -> ``t``;
  the palatal approximant ``j`` -> ``i``; labial-velar/-palatal approximants (``w ɥ``) ->
  ``u``; other palatal, velar, uvular, pharyngeal and glottal consonants -> ``k``.

Rules, multi-symbol tokens (after :func:`~facts.phonemes.features.parse_token` has dropped
tone and length and applied diacritics):

- any vowel present: the viseme of the nucleus vowel. The nucleus is the first vowel, except
  that a leading close vowel followed by a vowel at least close-mid is an on-glide (Mandarin
  ``ua``, ``iou``, ``yæ``), so the nucleus moves right. Diphthongs thus take their first
  element (``aɪ`` -> ``a``, ``ɪə`` -> ``i``) as in Polly; consonants next to a vowel
  (``ɑːɹ``, ``ja``, ``onɡ5``) give way to it;
- consonants only: an affricate (a plosive followed by a fricative, or tied with U+0361)
  takes its fricative release (``tʃ`` -> ``S``, ``ts`` -> ``s``), as in Polly; any other
  cluster or geminate (``sx``, ``dˤdˤ``) takes its first consonant; syllabic consonants
  keep their consonant's viseme (``n̩`` -> ``t``);
- specials: ``<pad>`` (the CTC blank) is listed as ``sil`` but the posterior policy
  (:mod:`facts.phonemes.posterior`) handles blank frames; ``<s>``, ``</s>``, ``<unk>`` and any
  other bracketed marker -> ``sil``; espeak's ``??`` (an unpronounceable input) -> ``sil``;
  a token with no segment left (the bare tone ``1``) -> ``sil``.

:func:`token_visemes` raises :class:`~facts.toolkit.errors.FactsError` naming the first token
it cannot interpret (a user vocabulary in another notation).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FactsError

from .features import HEIGHTS, Consonant, Segment, Vowel, parse_token
from .inventory import is_special, load_inventory
from .visemes import N_VISEMES, viseme_index

TABLE_PATH = Path(__file__).resolve().parent / "data" / "viseme_map.tsv"
UNKNOWN_MARKERS = ("??",)
_CORONAL = ("alveolar", "postalveolar", "retroflex")


def vowel_viseme(v: Vowel) -> str:
    """Viseme of a vowel from its height, backness and rounding."""
    if v.rounded:
        return "u" if v.height <= 1 else "O"
    if v.height <= 1:
        return "i"
    if v.height <= 3:
        return "e" if v.backness in ("front", "near-front") else "@"
    if v.height == 4:
        return "E"
    return "a"


def consonant_viseme(c: Consonant) -> str:
    """Viseme of a consonant from its place and manner."""
    if c.place == "bilabial":
        return "p"
    if c.place == "labiodental":
        return "f"
    if c.sibilant:
        return "s" if c.place in ("alveolar", "dental") else "S"
    if c.place == "dental":
        return "T" if c.manner == "fricative" else "t"
    if c.place in _CORONAL:
        return "r" if c.manner in ("trill", "approximant") else "t"
    if c.place == "alveolopalatal":
        return "S"
    if c.place == "palatal" and c.manner == "approximant":
        return "i"
    if c.place in ("labial-velar", "labial-palatal"):
        return "u"
    return "k"


def _describe(seg: Segment) -> str:
    f = seg.features
    if isinstance(f, Vowel):
        return f"{HEIGHTS[f.height]} {f.backness} {'rounded' if f.rounded else 'unrounded'}"
    return f"{f.place} {f.manner}"


def _nucleus(vowels: list[Segment]) -> int:
    i = 0
    while i < len(vowels) - 1 and vowels[i].features.height == 0 and vowels[i + 1].features.height >= 2:
        i += 1
    return i


def explain(token: str) -> tuple[str, str]:
    """``(viseme name, rule)`` for one token; the rule says which part decided and why."""
    if is_special(token):
        return "sil", "special token"
    if token in UNKNOWN_MARKERS:
        return "sil", "espeak marker for an unpronounceable input"
    parsed = parse_token(token)
    tone = f"; tone {parsed.tone} dropped" if parsed.tone else ""
    segs = parsed.segments
    if not segs:
        return "sil", f"no phone left{tone}"
    vowels = parsed.vowels
    if vowels:
        n = vowels[_nucleus(vowels)]
        kind = "vowel" if len(segs) == 1 else f"nucleus {n.symbol} of {len(segs)} segments"
        return vowel_viseme(n.features), f"{kind}: {_describe(n)}{tone}"
    first = segs[0]
    if len(segs) >= 2 and first.affricate_with_next:
        rel = segs[1]
        return consonant_viseme(rel.features), f"affricate: release {rel.symbol} {_describe(rel)}{tone}"
    kind = "consonant" if len(segs) == 1 else f"cluster: first consonant {first.symbol}"
    return consonant_viseme(first.features), f"{kind}: {_describe(first)}{tone}"


def token_viseme(token: str) -> int:
    """Viseme index of one token."""
    return viseme_index(explain(token)[0])


def token_visemes(tokens: Sequence[str]) -> np.ndarray:
    """Viseme index of each token, int64 ``[V]`` (the blank is ``sil`` here)."""
    out = np.empty(len(tokens), dtype=np.int64)
    for i, tok in enumerate(tokens):
        try:
            out[i] = token_viseme(tok)
        except FactsError as e:
            raise FactsError(f"vocabulary index {i}: {e}") from None
    return out


def viseme_matrix(tokens: Sequence[str]) -> np.ndarray:
    """One-hot float32 ``[V, 16]``: row ``i`` is token ``i``'s viseme."""
    m = np.zeros((len(tokens), N_VISEMES), dtype=np.float32)
    m[np.arange(len(tokens)), token_visemes(tokens)] = 1.0
    return m


def render_table(tokens: Sequence[str]) -> str:
    """The readable TSV: index, token, code points, viseme and the rule that chose it."""
    lines = [
        "# facts viseme map: generated by `python -m facts.phonemes.viseme_map --write`; do not edit.",
        "# Rules: see facts/phonemes/viseme_map.py. Columns are tab separated.",
        "index\ttoken\tcodepoints\tviseme\trule",
    ]
    for i, tok in enumerate(tokens):
        vis, rule = explain(tok)
        cps = " ".join(f"U+{ord(c):04X}" for c in tok)
        lines.append(f"{i}\t{tok}\t{cps}\t{vis}\t{rule}")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``--write`` regenerates ``data/viseme_map.tsv``; ``--check`` exits 1 if it is stale."""
    p = argparse.ArgumentParser(prog="python -m facts.phonemes.viseme_map", description=main.__doc__)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--write", action="store_true", help="regenerate the checked-in table")
    g.add_argument("--check", action="store_true", help="fail if the checked-in table is stale")
    args = p.parse_args(argv)
    text = render_table(load_inventory().tokens)
    if args.write:
        with atomic_file(TABLE_PATH) as tmp:
            tmp.write_text(text, encoding="utf-8")
        print(f"wrote {TABLE_PATH}")
        return 0
    current = TABLE_PATH.read_text(encoding="utf-8") if TABLE_PATH.exists() else ""
    if current != text:
        print(f"{TABLE_PATH} is stale: run python -m facts.phonemes.viseme_map --write", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
