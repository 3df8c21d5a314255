"""espeak-ng speech: phone timelines of the real audio, determinism, phone -> token mapping."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import numpy as np
import pytest

from facts.phonemes.inventory import inventory_from_tokens, load_inventory
from facts.phonemes.visemes import N_VISEMES, SIL, VISEMES
from facts.synth.espeak import Phone, speak, timeline
from facts.synth.phonemap import PhoneMapper, default_mapper, tokens_for_phones
from facts.synth.sentences import PANGRAMS, SENTENCES, choose_sentences, compose_sentence
from facts.toolkit.errors import FactsError

TEXT = "Bob paid for five blue boots. Then he went home."


@pytest.fixture(scope="module")
def speech():
    return speak(TEXT, voice="en+m3", rate=170, pitch=45)


def test_phones_tile_the_audio_they_came_from(speech):
    assert speech.rate == 22050 and speech.samples.dtype == np.float32
    starts = np.array([p.start_s for p in speech.phones])
    ends = np.array([p.end_s for p in speech.phones])
    assert (ends > starts).all() and (starts[1:] >= ends[:-1] - 1e-12).all()
    assert ends[-1] <= speech.duration + 1e-9
    assert [w.text for w in speech.words] == [
        "Bob", "paid", "for", "five", "blue", "boots", "Then", "he", "went", "home"]
    assert {p.word for p in speech.phones} == set(range(10))
    # stress marks were moved off the IPA
    assert any(p.stress == 1 for p in speech.phones) and not any("ˈ" in p.ipa or "ˌ" in p.ipa for p in speech.phones)
    # the sentence pause is a gap between phones, and it is quiet in the audio
    gaps = [(a.end_s, b.start_s) for a, b in zip(speech.phones, speech.phones[1:]) if b.start_s - a.end_s > 0.05]
    assert len(gaps) == 1
    a, b = (int(t * speech.rate) for t in gaps[0])
    vowel = next(p for p in speech.phones if p.ipa == "uː")
    v = speech.samples[int(vowel.start_s * speech.rate) : int(vowel.end_s * speech.rate)]
    assert np.sqrt(np.mean(speech.samples[a:b] ** 2)) < 0.1 * np.sqrt(np.mean(v**2))


def test_same_call_same_bytes_whatever_came_before(speech):
    speak("Something else entirely, at another rate.", voice="en+f2", rate=230)
    again = speak(TEXT, voice="en+m3", rate=170, pitch=45)
    assert again.samples.tobytes() == speech.samples.tobytes()
    assert again.phones == speech.phones


def test_same_bytes_in_another_process():
    """A breathy voice draws noise: it must be seeded, not taken from the process's state."""
    code = (
        "import hashlib; from facts.synth.espeak import speak; "
        "print(hashlib.sha256(speak('Paul paid a pound.', voice='en+f2', rate=190).samples.tobytes()).hexdigest())"
    )
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    here = hashlib.sha256(speak("Paul paid a pound.", voice="en+f2", rate=190).samples.tobytes()).hexdigest()
    assert other == here


def test_voices_and_rates_keep_the_phones_and_change_the_timing(speech):
    fast = speak(TEXT, voice="en+f4", rate=240, pitch=70)
    assert [p.ipa for p in fast.phones] == [p.ipa for p in speech.phones]
    assert fast.duration < 0.85 * speech.duration
    # "en-gb" names British English ("en" to espeak-ng), with or without a variant
    assert speak("Hello", voice="en-GB+m3").samples.tobytes() == speak("Hello", voice="en+m3").samples.tobytes()


@pytest.mark.parametrize(
    "kwargs, words",
    [({"text": "  "}, "empty"), ({"text": "hi", "voice": "no-such-voice"}, "not found"),
     ({"text": "hi", "rate": 10}, "rate must be in 80..450"), ({"text": "hi", "pitch": 101}, "pitch must be")],
)
def test_bad_requests_are_clear_errors(kwargs, words):
    with pytest.raises(FactsError, match=words):
        speak(**kwargs)


def test_timeline_from_events():
    # two phones, a pause, one phone; a word event at each text position
    events = [[1, 1, 2, 0, 1], [7, 1, 0, 10, "ˈa"], [7, 1, 0, 30, "b"], [7, 1, 0, 50, ""], [1, 4, 1, 60, 2],
              [7, 4, 0, 60, "ˌc"]]
    phones, words = timeline(events, 100, 10, "ab c")
    assert phones == (Phone(1.0, 3.0, "a", 1, 0), Phone(3.0, 5.0, "b", 0, 0), Phone(6.0, 10.0, "c", 2, 1))
    assert [(w.start_s, w.end_s, w.text) for w in words] == [(1.0, 5.0, "ab"), (6.0, 10.0, "c")]


def test_phones_reported_at_an_earlier_word_stay_in_order():
    # espeak speaks "12 3" with phones tagged 0, 0, 1, 0 (a number's parts alternate)
    events = [[1, 1, 2, 0, 1], [1, 4, 1, 0, 1], [7, 1, 0, 0, "a"], [7, 1, 0, 10, "b"],
              [7, 4, 0, 20, "c"], [7, 1, 0, 30, "d"]]
    phones, words = timeline(events, 40, 10, "12 3")
    assert [p.word for p in phones] == [0, 0, 1, 1]
    assert [(w.start_s, w.end_s) for w in words] == [(0.0, 2.0), (2.0, 4.0)]
    spoken = speak("In 1995 we met at 5 pm.").words
    assert all(a.end_s <= b.start_s for a, b in zip(spoken, spoken[1:]))


def test_word_texts_survive_non_ascii_punctuation():
    words = speak("Zoë’s “quotes”, naïvely (well-known).").words
    assert [w.text for w in words] == ["Zoë’s", "quotes", "naïvely", "well-known"]


def test_phone_mapping_exact_and_fallbacks():
    m = default_mapper()
    tok = m.inventory.tokens
    assert [tok[i] for i in m.tokens("aʊ")] == ["aʊ"]
    assert [tok[i] for i in m.tokens("t͡ʃ")] == ["tʃ"]
    small = PhoneMapper(inventory_from_tokens(["<pad>", "a", "ʊ", "ɔ", "t", "ʃ"]))
    st = small.inventory.tokens
    assert [st[i] for i in small.tokens("aʊ")] == ["a", "ʊ"]  # diphthong split
    assert [st[i] for i in small.tokens("ɔː")] == ["ɔ"]  # length dropped
    assert [st[i] for i in small.tokens("t͡ʃ")] == ["t", "ʃ"]
    with pytest.raises(FactsError, match=r"'ɬ' \(U\+026C\)"):
        small.tokens("ɬ")
    spans = tokens_for_phones([Phone(0.0, 0.3, "aʊ")], small)
    assert [(s.start_s, s.end_s, st[s.token]) for s in spans] == [(0.0, 0.15, "a"), (0.15, 0.3, "ʊ")]


def test_sentences_cover_every_viseme_through_espeak():
    mapper = default_mapper()
    # one utterance of all sentences: espeak speaks them one after another, as separately
    phones = speak(" ".join(PANGRAMS + SENTENCES)).phones
    seen = {mapper.viseme(span.token) for span in tokens_for_phones(phones, mapper)}
    assert [VISEMES[v] for v in range(N_VISEMES) if v != SIL and v not in seen] == []
    assert len(PANGRAMS) == 7


def test_sentence_choice_is_seeded_and_unbounded():
    a, b = choose_sentences(120, seed=3), choose_sentences(120, seed=3)
    assert a == b and len(set(a)) == 120 and a[:7] == list(PANGRAMS)
    assert choose_sentences(120, seed=4)[7:20] != a[7:20]
    assert compose_sentence(np.random.default_rng(0)).endswith(".")
    assert load_inventory().tokens == default_mapper().inventory.tokens
