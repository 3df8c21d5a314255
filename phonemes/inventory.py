"""The recogniser's token inventory: tokens by index, the CTC blank and the special tokens.

:func:`load_inventory` reads a Hugging Face style ``vocab.json`` (token -> index); without a
path it reads the bundled ``data/vocab_xlsr53_espeak.json`` (392 tokens of
``facebook/wav2vec2-xlsr-53-espeak-cv-ft``: ``<pad>`` = 0 is the blank, then ``<s>``,
``</s>``, ``<unk>``, then espeak-ng IPA phones). :func:`inventory_for_model` prefers a
``vocab.json`` beside a model file, so a user's own export brings its own vocabulary.

Always look tokens up by index: some tokens render alike but differ in code points (191 is
``u`` + combining tilde, 374 is precomposed ``ũ``). :func:`load_inventory` raises
:class:`~facts.toolkit.errors.FormatError` for a missing, malformed or gapped vocabulary.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

from facts.toolkit.errors import FormatError
from facts.toolkit.json_input import read_json

DEFAULT_VOCAB = Path(__file__).resolve().parent / "data" / "vocab_xlsr53_espeak.json"
VOCAB_NAME = "vocab.json"
#: Names a CTC blank goes by, in order of preference.
BLANK_NAMES = ("<pad>", "[PAD]", "<blank>", "<eps>")
_SPECIAL = re.compile(r"^(<[^<>]+>|\[[A-Z]+\]|\|)$")


def is_special(token: str) -> bool:
    """Whether ``token`` is a non-phone marker (``<s>``, ``</s>``, ``<unk>``, ``[UNK]``, ``|``)."""
    return bool(_SPECIAL.match(token))


@dataclass(frozen=True)
class Inventory:
    """Tokens by index. ``blank`` is the CTC blank's index; ``specials`` all non-phone indices."""

    tokens: tuple[str, ...]
    blank: int
    specials: frozenset[int]
    sha256: str
    source: Path | None = None

    def __len__(self) -> int:
        return len(self.tokens)

    def index(self, token: str) -> int:
        """Index of ``token`` (exact code points); :class:`KeyError` if absent."""
        try:
            return self.tokens.index(token)
        except ValueError:
            raise KeyError(f"token {token!r} is not in the inventory ({self.source or 'built in'})") from None

    def phone_indices(self) -> list[int]:
        """Indices of the tokens that are phones (neither blank nor special)."""
        return [i for i in range(len(self.tokens)) if i not in self.specials]


def tokens_sha256(tokens: tuple[str, ...]) -> str:
    """Hash of the tokens in index order (independent of the JSON file's layout)."""
    return hashlib.sha256(json.dumps(list(tokens), ensure_ascii=False).encode("utf-8")).hexdigest()


def inventory_from_tokens(tokens: tuple[str, ...] | list[str], source: Path | None = None) -> Inventory:
    """An :class:`Inventory` from tokens in index order; the blank is found by name."""
    tokens = tuple(tokens)
    blank = next((tokens.index(n) for n in BLANK_NAMES if n in tokens), None)
    if blank is None:
        raise FormatError(source, f"no CTC blank token (expected one of {', '.join(BLANK_NAMES)})")
    specials = frozenset(i for i, t in enumerate(tokens) if is_special(t) or i == blank)
    return Inventory(tokens=tokens, blank=blank, specials=specials, sha256=tokens_sha256(tokens), source=source)


def load_inventory(path: str | os.PathLike[str] | None = None) -> Inventory:
    """Read a ``vocab.json`` (token -> index, indices 0..V-1 each once); default: bundled."""
    path = Path(path) if path is not None else DEFAULT_VOCAB
    data = read_json(path, "vocabulary file")
    if not isinstance(data, dict) or not data:
        raise FormatError(path, "a vocabulary must be a non-empty JSON object of token -> index")
    by_index: dict[int, str] = {}
    for token, idx in data.items():
        if not isinstance(idx, int) or isinstance(idx, bool) or idx < 0:
            raise FormatError(path, f"index {idx!r} is not a non-negative integer", column=token)
        if idx in by_index:
            raise FormatError(path, f"index {idx} is used twice ({by_index[idx]!r} and {token!r})", column=token)
        by_index[idx] = token
    missing = [i for i in range(len(by_index)) if i not in by_index]
    if missing:
        raise FormatError(path, f"indices must run 0..{len(by_index) - 1} without gaps; {missing[0]} is missing")
    return inventory_from_tokens([by_index[i] for i in range(len(by_index))], source=path)


def inventory_for_model(model: str | os.PathLike[str], vocab: str | os.PathLike[str] | None = None) -> Inventory:
    """The vocabulary for ``model``: ``vocab`` if given, else ``vocab.json`` beside it, else the default."""
    if vocab is not None:
        return load_inventory(vocab)
    beside = Path(model).resolve().parent / VOCAB_NAME
    return load_inventory(beside if beside.is_file() else None)
