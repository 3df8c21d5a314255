"""A built-in English forced aligner: transcript + speech -> timed phones, with pocketsphinx.

Offers :func:`align_transcript` and :func:`normalise_transcript`. It needs the optional
package ``pocketsphinx`` (5.x, ``pip install 'facts[speech]'``), whose wheel carries the
en-us acoustic model and the CMU pronouncing dictionary; nothing is downloaded.

How it aligns: the audio is mixed to mono, resampled to 16 kHz (the only rate the bundled
model reads; at other rates pocketsphinx fails without saying so), padded with 0.3 s of
silence at each end (its alignment grammar expects to start and end in silence) and decoded
twice, once for word boundaries and once for phones, with pocketsphinx's dither on and
seeded (noise of about one bit keeps digital silence, as in synthetic speech, from
derailing its features; the seed makes the result repeatable), wide beams and no best-path
pass (both of which otherwise lose the last words of some sentences). A first pass that
does not reach the end of the transcript is an error, never a partial alignment. Phone
times come in 10 ms frames; silences and fillers become silence intervals. The phone set is
ARPAbet without stress, mapped to the inventory as :mod:`facts.phonemes.arpabet` says
(``AH`` is ``ʌ``, ``ER`` is ``ɜː``).

Transcript rules (:func:`normalise_transcript`): case is ignored; punctuation between and
around words is dropped (hyphens and slashes split words; apostrophes inside a word stay, as
in ``don't``); digits and symbols such as ``&`` or ``%`` are refused, listing them all,
because how to say them ("1999": nineteen ninety-nine or one thousand...) is the speaker's
choice: write them as spoken.

``pronounce`` maps words to ARPAbet pronunciations (``{"facts": "F AE K T S"}``; stress
digits are ignored). A pronunciation given for a word the dictionary already has replaces
the dictionary's.

Raises :class:`~facts.toolkit.errors.MissingDependencyError` without pocketsphinx and
:class:`~facts.toolkit.errors.FactsError` for: an empty transcript, numbers or symbols in it,
words missing from the dictionary (all listed), bad ``pronounce`` entries, empty audio, or
audio that cannot be aligned to the transcript.
"""

from __future__ import annotations

import os
import re
import unicodedata
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from facts.toolkit.errors import FactsError, MissingDependencyError
from facts.toolkit.resample import resample_audio

from ..arpabet import CORE_PHONES, arpabet_to_ipa, strip_stress
from ..inventory import Inventory
from ..phone_intervals import PhoneInterval, token_lookup

if TYPE_CHECKING:
    from facts.toolkit.wav import Audio

#: The sample rate of pocketsphinx's bundled en-us acoustic model.
MODEL_RATE = 16000
#: Silence added before and after the speech (seconds), removed from the returned times.
PAD_SECONDS = 0.3
#: Seed of pocketsphinx's dither, so the same input always aligns the same way.
DITHER_SEED = 1
#: Search beams far wider than pocketsphinx's recognition defaults (1e-48): a forced
#: alignment has one path to keep, and the default beams lose it on some clean sentences.
BEAMS = {"beam": 1e-100, "pbeam": 1e-100, "wbeam": 1e-80}

#: Punctuation dropped from around words (it is not spoken).
_SILENT_PUNCT = ".,;:!?\"()[]{}<>«»“”„‘’'`´…*_~"
_SEPARATORS = re.compile(r"[\s\-‐‑‒–—―/]+")
_ALTERNATE = re.compile(r"\(\d+\)")
_APOSTROPHES = str.maketrans({"’": "'", "‘": "'", "`": "'", "´": "'"})


def normalise_transcript(transcript: str) -> list[str]:
    """The transcript's words, lower-cased, as the dictionary spells them (module notes)."""
    text = unicodedata.normalize("NFKC", transcript).translate(_APOSTROPHES).lower()
    words: list[str] = []
    numbers: list[str] = []
    symbols: list[str] = []
    for raw in _SEPARATORS.split(text):
        word = raw.strip(_SILENT_PUNCT)
        if not word:
            continue
        if any(c.isdigit() for c in word):
            numbers.append(raw)
            continue
        odd = [c for c in word if not (c.isalpha() or c == "'")]
        if odd:
            symbols.append(raw)
            continue
        words.append(word)
    problems = []
    if numbers:
        problems.append("numbers " + ", ".join(repr(n) for n in numbers))
    if symbols:
        problems.append("symbols " + ", ".join(repr(s) for s in symbols))
    if problems:
        raise FactsError(f"the transcript has {' and '.join(problems)}: write them as words, as they are spoken")
    if not words:
        raise FactsError("the transcript has no words to align")
    return words


def _pocketsphinx() -> Any:
    try:
        import pocketsphinx
    except ImportError:
        raise MissingDependencyError("pocketsphinx", "aligning a transcript (--aligner pocketsphinx)",
                                     extra="speech") from None
    return pocketsphinx


def _decoder(ps: Any) -> Any:
    model = ps.get_model_path()
    hmm = os.path.join(model, "en-us", "en-us")
    dictionary = os.path.join(model, "en-us", "cmudict-en-us.dict")
    for p in (hmm, dictionary):
        if not os.path.exists(p):
            raise FactsError(f"pocketsphinx's bundled English model is missing ({p}): reinstall pocketsphinx")
    return ps.Decoder(
        hmm=hmm,
        dict=dictionary,
        lm=None,
        samprate=MODEL_RATE,
        dither=True,
        seed=DITHER_SEED,
        # The best-path pass may end the utterance with a one-frame fake "</s>", dropping
        # the last words; pocketsphinx's own `align` command turns it off for this reason.
        bestpath=False,
        loglevel="FATAL",
        **BEAMS,
    )


def _add_pronunciations(decoder: Any, words: list[str], pronounce: Mapping[str, str]) -> list[str]:
    """Add ``pronounce`` to the decoder under private names; return ``words`` using them.

    Private names let a user's pronunciation replace one the dictionary already has
    (pocketsphinx refuses to redefine a word).
    """
    bad: list[str] = []
    checked: list[tuple[str, str]] = []
    for word, phones in sorted(pronounce.items()):
        keys = normalise_transcript(word) if word.strip() else []
        arpa = strip_stress(phones)
        wrong = [p for p in arpa.split() if p not in CORE_PHONES]
        if len(keys) != 1:
            bad.append(f"{word!r} is not one word")
        elif wrong or not arpa:
            bad.append(f"{word}={phones!r} has " + (f"unknown phones {' '.join(wrong)}" if wrong else "no phones"))
        else:
            checked.append((keys[0], arpa))
    if bad:
        raise FactsError(f"bad pronunciations ({'; '.join(bad)}): "
                         f"give one word = ARPAbet phones from {' '.join(CORE_PHONES)}")
    renamed: dict[str, str] = {}
    for i, (word, arpa) in enumerate(checked):
        renamed[word] = f"facts-user-word-{i}"
        # Rebuilding the search is slow, so only the last word triggers it.
        decoder.add_word(renamed[word], arpa, update=i == len(checked) - 1)
    return [renamed.get(w, w) for w in words]


def _pcm16(audio: Audio) -> tuple[bytes, float]:
    x = np.asarray(audio.samples, dtype=np.float32)
    if x.ndim == 2:
        x = x.mean(axis=1)
    if x.ndim != 1 or x.size == 0:
        raise FactsError(f"{audio.source or '<audio>'}: the audio has no samples to align")
    rate = int(audio.rate)
    duration = x.size / rate
    if rate != MODEL_RATE:
        x = resample_audio(x, rate, MODEL_RATE, source=audio.source)
    pad = np.zeros(int(round(PAD_SECONDS * MODEL_RATE)), dtype=np.float32)
    x = np.concatenate([pad, x, pad])
    return (np.clip(x, -1.0, 1.0) * 32767.0).round().astype("<i2").tobytes(), duration


def _decode_twice(decoder: Any, words: list[str], pcm: bytes) -> Any:
    text = " ".join(words)
    failure = FactsError(
        "pocketsphinx could not align the transcript to the audio: check that the audio says "
        f"exactly these words ({text[:80]}{'...' if len(text) > 80 else ''}) and is English speech"
    )
    try:
        decoder.set_align_text(text)
        decoder.start_utt()
        decoder.process_raw(pcm, full_utt=True)
        decoder.end_utt()
        hyp = decoder.hyp()
        # Without reaching the grammar's final state the search returns a partial path.
        if hyp is None or _ALTERNATE.sub("", hyp.hypstr).split() != words:
            raise failure
        decoder.set_alignment()
        decoder.start_utt()
        decoder.process_raw(pcm, full_utt=True)
        decoder.end_utt()
    except RuntimeError:
        raise failure from None
    alignment = decoder.get_alignment()
    if alignment is None:
        raise failure
    return alignment


def align_transcript(
    audio: Audio, transcript: str, inventory: Inventory, pronounce: Mapping[str, str] | None = None
) -> list[PhoneInterval]:
    """Timed phones of ``audio`` (a :class:`facts.toolkit.wav.Audio`) saying ``transcript``.

    ``inventory`` gives the token indices (:func:`facts.phonemes.inventory.load_inventory`);
    ``pronounce`` adds or replaces word pronunciations in ARPAbet. Times are seconds from
    the start of ``audio``; silence is returned as intervals with token ``None``.
    """
    ps = _pocketsphinx()
    words = normalise_transcript(transcript)
    decoder = _decoder(ps)
    words = _add_pronunciations(decoder, words, pronounce or {})
    missing = sorted({w for w in words if decoder.lookup_word(w) is None})
    if missing:
        raise FactsError(
            f"not in pocketsphinx's English dictionary: {', '.join(repr(w) for w in missing)}; "
            "give their pronunciations in ARPAbet "
            f'with --pronounce WORD="PHONES" (as cat="K AE T")'
        )
    pcm, duration = _pcm16(audio)
    alignment = _decode_twice(decoder, words, pcm)
    frate = float(decoder.config["frate"])
    return _intervals(alignment, frate, duration, token_lookup(inventory))


def _intervals(alignment: Any, frate: float, duration: float, index: Mapping[str, int]) -> list[PhoneInterval]:
    out: list[PhoneInterval] = []
    for word in alignment:
        for phone in word:
            start = max(phone.start / frate - PAD_SECONDS, 0.0)
            end = min((phone.start + phone.duration) / frate - PAD_SECONDS, duration)
            if end <= start:
                continue
            name = str(phone.name)
            token = _phone_token(name, index)
            out.append(PhoneInterval(start, end, token, name))
    return out


def _phone_token(name: str, index: Mapping[str, int]) -> int | None:
    """Inventory index of a pocketsphinx phone; None for SIL and fillers (``+NSN+``)."""
    if name == "SIL" or name.startswith("+"):
        return None
    ipa = arpabet_to_ipa(name)
    if ipa is None or ipa not in index:
        raise FactsError(f"pocketsphinx produced the phone {name!r}, which has no token in the inventory")
    return index[ipa]

