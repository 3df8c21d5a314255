"""ARPAbet (CMUdict / MFA English / pocketsphinx phones) to the recogniser's IPA tokens.

Offers :data:`CORE_PHONES` (the 39 phones of CMUdict), :data:`EXTRA_PHONES` (TIMIT and
Buckeye symbols some aligners emit), :func:`parse_arpabet` and :func:`arpabet_to_ipa`. The
IPA strings are tokens of the default 392-token inventory written the way espeak-ng writes
American English (``ɑː`` for AA, ``ɔː`` for AO, ``uː`` for UW), so every phone maps to one
inventory index; callers look that index up with the inventory, never by comparing
rendered strings.

Stress digits (``AH0``, ``IY1``) are accepted. They matter for two phones only: unstressed
``AH0`` is schwa ``ə`` and ``ER0`` is ``ɚ``; ``AH``/``ER`` with stress 1 or 2, or with no
digit at all (pocketsphinx's dictionary has none), are ``ʌ`` and ``ɜː``, ARPAbet's own
definitions of those symbols. Labels are matched case-insensitively. Nothing here raises:
an unknown label gives ``None`` and the caller reports it.
"""

from __future__ import annotations

import re
from types import MappingProxyType
from typing import Mapping

#: The 39 phones of CMUdict (and of MFA's ``english_us_arpa`` and pocketsphinx's en-us
#: model), each to its IPA inventory token.
CORE_IPA: Mapping[str, str] = MappingProxyType(
    {
        # vowels (stress-bearing)
        "AA": "ɑː",
        "AE": "æ",
        "AH": "ʌ",
        "AO": "ɔː",
        "AW": "aʊ",
        "AY": "aɪ",
        "EH": "ɛ",
        "ER": "ɜː",
        "EY": "eɪ",
        "IH": "ɪ",
        "IY": "iː",
        "OW": "oʊ",
        "OY": "ɔɪ",
        "UH": "ʊ",
        "UW": "uː",
        # consonants
        "B": "b",
        "CH": "tʃ",
        "D": "d",
        "DH": "ð",
        "F": "f",
        "G": "ɡ",
        "HH": "h",
        "JH": "dʒ",
        "K": "k",
        "L": "l",
        "M": "m",
        "N": "n",
        "NG": "ŋ",
        "P": "p",
        "R": "ɹ",
        "S": "s",
        "SH": "ʃ",
        "T": "t",
        "TH": "θ",
        "V": "v",
        "W": "w",
        "Y": "j",
        "Z": "z",
        "ZH": "ʒ",
    }
)
CORE_PHONES: tuple[str, ...] = tuple(CORE_IPA)

#: Symbols outside CMUdict that TIMIT-style and Buckeye-style alignments use. Stop closures
#: (``BCL`` ...) take their stop's token: the articulators are already in the stop's shape,
#: which is what a viseme describes.
EXTRA_IPA: Mapping[str, str] = MappingProxyType(
    {
        "AX": "ə",
        "AXH": "ə",
        "AXR": "ɚ",
        "IX": "ᵻ",
        "UX": "ʉ",
        "DX": "ɾ",
        "NX": "n",
        "EL": "əl",
        "EM": "m",
        "EN": "n",
        "ENG": "ŋ",
        "Q": "ʔ",
        "HV": "h",
        "WH": "w",
        "BCL": "b",
        "DCL": "d",
        "GCL": "ɡ",
        "PCL": "p",
        "TCL": "t",
        "KCL": "k",
    }
)
EXTRA_PHONES: tuple[str, ...] = tuple(EXTRA_IPA)

#: Vowels whose unstressed form (digit 0) is a different token.
UNSTRESSED_IPA: Mapping[str, str] = MappingProxyType({"AH": "ə", "ER": "ɚ"})

_LABEL = re.compile(r"^([A-Za-z]+)([012])?$")


def parse_arpabet(label: str) -> tuple[str, int | None] | None:
    """Split an ARPAbet label into (upper-case phone, stress digit or None); None if not one."""
    m = _LABEL.match(label.strip())
    if not m:
        return None
    phone = m.group(1).upper()
    if phone not in CORE_IPA and phone not in EXTRA_IPA:
        return None
    return phone, None if m.group(2) is None else int(m.group(2))


def arpabet_to_ipa(label: str) -> str | None:
    """The IPA inventory token for an ARPAbet label (``AH0`` -> ``ə``); None if not ARPAbet."""
    parsed = parse_arpabet(label)
    if parsed is None:
        return None
    phone, stress = parsed
    if stress == 0 and phone in UNSTRESSED_IPA:
        return UNSTRESSED_IPA[phone]
    return CORE_IPA.get(phone) or EXTRA_IPA[phone]


def strip_stress(phones: str) -> str:
    """A space-separated ARPAbet pronunciation with stress digits removed, upper-cased."""
    return " ".join(re.sub(r"[012]$", "", p).upper() for p in phones.split())
