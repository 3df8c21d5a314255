"""The built-in English aligner against espeak-ng's own phone timings, and its error cases.

Accuracy: espeak-ng reports the sample at which each phoneme starts, so its speech comes with
true phone onsets. Its phones (espeak's IPA) and pocketsphinx's (CMUdict ARPAbet) differ in
places (vowel qualities, reductions), so both sequences are mapped to broad classes (a
consonant's viseme; every vowel, j and w one class "V"), matched in order by
:class:`difflib.SequenceMatcher`, and the onsets of matched phones compared.
"""

from __future__ import annotations

import difflib
import sys

import numpy as np
import pytest

pytest.importorskip("pocketsphinx")
pytest.importorskip("espeakng_loader")

from facts.phonemes.inventory import load_inventory
from facts.phonemes.phone_intervals import PhoneInterval, token_lookup
from facts.phonemes.sources.pocketsphinx_aligner import align_transcript, normalise_transcript
from facts.phonemes.sources.textgrid_source import ipa_token
from facts.phonemes.viseme_map import token_visemes
from facts.phonemes.visemes import VISEMES
from facts.synth.espeak import Speech, speak
from facts.toolkit.errors import FactsError, MissingDependencyError
from facts.toolkit.resample import resample_audio
from facts.toolkit.wav import Audio

INV = load_inventory()
IDX = token_lookup(INV)
VIS = token_visemes(INV.tokens)
TEXT = "The quick brown fox jumps over the lazy dog."


def _audio(samples: np.ndarray, rate: int) -> Audio:
    return Audio(samples=samples.astype(np.float32), rate=rate, channels=1, source=None)


@pytest.fixture(scope="module")
def speech() -> Speech:
    return speak(TEXT, voice="en-us")


@pytest.fixture(scope="module")
def aligned(speech: Speech) -> list[PhoneInterval]:
    return align_transcript(_audio(speech.samples, speech.rate), TEXT, INV, {})


def _broad(token: int) -> str:
    v = VISEMES[VIS[token]]
    return "V" if v in "iu@aeEO" else v


def onset_errors(speech: Speech, intervals: list[PhoneInterval]) -> tuple[np.ndarray, int]:
    """Onset errors (s) of the matched phones, and how many espeak phones there were."""
    ref = [(p.start_s, ipa_token(p.ipa, IDX)) for p in speech.phones]
    assert all(tok is not None for _, tok in ref), [p.ipa for p in speech.phones]
    got = [iv for iv in intervals if iv.token is not None]
    a = [_broad(tok) for _, tok in ref]
    b = [_broad(iv.token) for iv in got]
    errors = []
    for block in difflib.SequenceMatcher(None, a, b, autojunk=False).get_matching_blocks():
        for j in range(block.size):
            errors.append(abs(ref[block.a + j][0] - got[block.b + j].start))
    return np.array(errors), len(ref)


def test_phones_land_near_espeak_onsets(speech, aligned):
    errors, n_ref = onset_errors(speech, aligned)
    median, p90 = float(np.median(errors)), float(np.percentile(errors, 90))
    within = float((errors <= 0.05).mean())
    print(f"\nmatched {errors.size}/{n_ref} phones; onset error median {median * 1000:.1f} ms, "
          f"p90 {p90 * 1000:.1f} ms, within 50 ms {within:.0%}")
    # Measured: 31/31 matched, median 14.5 ms, p90 35.6 ms, 90% within 50 ms. Stops are the
    # largest errors (espeak starts them at the closure, the model often at the burst), so the
    # bound is on the median and on a large majority rather than on every phone.
    assert errors.size >= 0.8 * n_ref
    assert median <= 0.025
    assert within >= 0.8


def test_intervals_tile_the_audio_in_order(speech, aligned):
    duration = speech.samples.size / speech.rate
    assert aligned[0].start == 0.0 and aligned[-1].end <= duration + 1e-9
    for prev, cur in zip(aligned, aligned[1:]):
        assert cur.start == pytest.approx(prev.end, abs=1e-9)
    assert [iv.label for iv in aligned if iv.token is not None][:4] == ["DH", "AH", "K", "W"]


def test_any_sample_rate_aligns_alike(speech, aligned):
    x48 = resample_audio(speech.samples, speech.rate, 48000)
    again = align_transcript(_audio(x48, 48000), TEXT, INV, {})
    assert [iv.label for iv in again] == [iv.label for iv in aligned]
    diffs = np.abs(np.array([iv.start for iv in again]) - np.array([iv.start for iv in aligned]))
    assert np.median(diffs) <= 0.01


def test_pronounce_adds_a_missing_word(speech):
    text = "The quick brown fawks jumps over the lazy dog"
    with pytest.raises(FactsError, match="'fawks'"):
        align_transcript(_audio(speech.samples, speech.rate), text, INV, {})
    ivs = align_transcript(_audio(speech.samples, speech.rate), text, INV, {"Fawks": "F AA1 K S"})
    labels = [iv.label for iv in ivs if iv.token is not None]
    assert labels[10:14] == ["F", "AA", "K", "S"]


def test_missing_words_are_listed_together():
    audio = _audio(np.zeros(1600), 16000)
    with pytest.raises(FactsError) as err:
        align_transcript(audio, "the zorblax sat on a glimbo, zorblax", INV, {})
    assert "not in pocketsphinx's English dictionary: 'glimbo', 'zorblax';" in str(err.value)
    assert "--pronounce" in str(err.value)


def test_bad_pronunciations_are_listed_together():
    audio = _audio(np.zeros(1600), 16000)
    with pytest.raises(FactsError) as err:
        align_transcript(audio, "cat", INV, {"zorb": "Z AX R B", "two words": "T UW", "blank": " "})
    msg = str(err.value)
    assert "zorb='Z AX R B' has unknown phones AX" in msg
    assert "'two words' is not one word" in msg
    assert "blank=' ' has no phones" in msg


def test_audio_that_does_not_say_the_text_is_a_clear_error():
    audio = _audio(np.zeros(4000), 16000)
    with pytest.raises(FactsError, match="could not align the transcript"):
        align_transcript(audio, "the quick brown fox jumps over the lazy dog " * 3, INV, {})
    with pytest.raises(FactsError, match="no samples"):
        align_transcript(_audio(np.zeros(0), 16000), "cat", INV, {})


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("Hello, World!", ["hello", "world"]),
        ("Don’t stop -- the well-known (red) \"car\".", ["don't", "stop", "the", "well", "known", "red", "car"]),
        ("  MIXED   case\ttabs\nlines ", ["mixed", "case", "tabs", "lines"]),
    ],
)
def test_transcript_normalisation(text, words):
    assert normalise_transcript(text) == words


def test_numbers_and_symbols_are_refused_all_at_once():
    with pytest.raises(FactsError, match=r"numbers '42', '3rd', '50%' and symbols '&', '@home'"):
        normalise_transcript("I saw 42 cats & the 3rd had 50% of a tail @home")
    with pytest.raises(FactsError, match="no words"):
        normalise_transcript(" ... !")


def test_without_pocketsphinx_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "pocketsphinx", None)
    with pytest.raises(MissingDependencyError, match=r"pip install 'facts\[speech\]'"):
        align_transcript(_audio(np.zeros(1600), 16000), "cat", INV, {})


def test_the_last_word_is_aligned_too():
    # With pocketsphinx's default best-path pass and beams this sentence came back without
    # "jugs" (a partial path, reported as success); the aligner must never return that.
    text = "Pack my box with five dozen jugs."
    sp = speak(text, voice="en-us")
    labels = [iv.label for iv in align_transcript(_audio(sp.samples, sp.rate), text, INV, {}) if iv.token is not None]
    assert labels[-4:] == ["JH", "AH", "G", "Z"]
