"""The 16 viseme classes of the paper: ``sil`` plus Amazon Polly en-GB's 15 visemes.

Index order is fixed (files store indices): ``VISEMES[0]`` is ``sil``. ``BILABIAL`` is the
``p`` class (p, b, m), the one whose lips must close; ``LABIODENTAL`` is ``f`` (f, v).
"""

from __future__ import annotations

VISEMES: tuple[str, ...] = ("sil", "p", "t", "S", "T", "f", "k", "i", "r", "s", "u", "@", "a", "e", "E", "O")
N_VISEMES: int = len(VISEMES)
SIL: int = 0
BILABIAL: int = VISEMES.index("p")
LABIODENTAL: int = VISEMES.index("f")


def viseme_index(name: str) -> int:
    """Index of viseme ``name``; :class:`KeyError` listing the known names if absent."""
    try:
        return VISEMES.index(name)
    except ValueError:
        raise KeyError(f"unknown viseme {name!r}; known: {' '.join(VISEMES)}") from None
