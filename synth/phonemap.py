"""espeak-ng IPA phones to the recogniser's token inventory (and so to visemes).

:class:`PhoneMapper` turns one espeak phone (stress marks already removed, see
:mod:`facts.synth.espeak`) into one or more inventory token indices, trying in order:

1. the phone itself, code point for code point;
2. the phone without tie bars (U+0361, U+035C) and syllabic or non-syllabic marks
   (U+0329, U+032F): ``t͡ʃ`` -> ``tʃ``;
3. that, without length marks (``ː``, ``ˑ``; ASCII ``:`` too): ``ɔː`` -> ``ɔ``;
4. a split into the fewest known tokens, longest first, of the form from step 2, then from
   step 3 (a diphthong or cluster the inventory lacks as one unit: ``aʊ`` -> ``a`` + ``ʊ``).

A split phone's interval is shared equally among its parts (:func:`tokens_for_phones`).
A phone that none of these maps raises :class:`~facts.toolkit.errors.FactsError` naming it
and its code points. British English from espeak-ng maps by step 1 throughout.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from facts.phonemes.inventory import Inventory, load_inventory
from facts.phonemes.viseme_map import token_visemes
from facts.toolkit.errors import FactsError

from .espeak import Phone

_TIES = str.maketrans("", "", "\u0361\u035c\u0329\u032f")
_LENGTH = str.maketrans("", "", "ːˑ:")


@dataclass(frozen=True)
class TokenSpan:
    """An inventory token over ``[start_s, end_s)``, from phone number ``phone``."""

    start_s: float
    end_s: float
    token: int
    phone: int


class PhoneMapper:
    """Maps espeak IPA phones onto ``inventory`` tokens (default: the bundled one)."""

    def __init__(self, inventory: Inventory | None = None) -> None:
        self.inventory = inventory or load_inventory()
        self._index = {self.inventory.tokens[i]: i for i in self.inventory.phone_indices()}
        self._longest = max(len(t) for t in self._index)
        self._visemes = token_visemes(self.inventory.tokens)
        self._cache: dict[str, tuple[int, ...]] = {}

    def _split(self, s: str) -> tuple[int, ...] | None:
        # fewest tokens covering s exactly (dynamic programming over prefixes)
        best: list[tuple[int, ...] | None] = [()] + [None] * len(s)
        for end in range(1, len(s) + 1):
            for size in range(min(self._longest, end), 0, -1):
                prev = best[end - size]
                tok = self._index.get(s[end - size : end])
                if prev is not None and tok is not None:
                    cand = prev + (tok,)
                    if best[end] is None or len(cand) < len(best[end]):
                        best[end] = cand
        return best[-1]

    def tokens(self, ipa: str) -> tuple[int, ...]:
        """Token indices for one phone; :class:`FactsError` naming it if none fits."""
        hit = self._cache.get(ipa)
        if hit is not None:
            return hit
        plain = ipa.translate(_TIES)
        short = plain.translate(_LENGTH)
        found: tuple[int, ...] | None = None
        for form in (ipa, plain, short):
            if form in self._index:
                found = (self._index[form],)
                break
        if found is None and plain:
            found = self._split(plain) or (self._split(short) if short else None)
        if not found:
            cps = " ".join(f"U+{ord(c):04X}" for c in ipa)
            raise FactsError(
                f"espeak phone {ipa!r} ({cps}) has no token in the inventory {self.inventory.source or ''}".rstrip()
            )
        self._cache[ipa] = found
        return found

    def viseme(self, token: int) -> int:
        """Viseme index of one token."""
        return int(self._visemes[token])


def tokens_for_phones(phones: Sequence[Phone], mapper: PhoneMapper) -> list[TokenSpan]:
    """Each phone as one or more token spans (a split phone's parts share its time equally)."""
    spans: list[TokenSpan] = []
    for k, p in enumerate(phones):
        toks = mapper.tokens(p.ipa)
        edges = np.linspace(p.start_s, p.end_s, len(toks) + 1)
        spans += [TokenSpan(float(edges[j]), float(edges[j + 1]), t, k) for j, t in enumerate(toks)]
    return spans


@lru_cache(maxsize=1)
def default_mapper() -> PhoneMapper:
    """A shared mapper over the bundled inventory."""
    return PhoneMapper()
