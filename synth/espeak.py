"""Speech from libespeak-ng: audio plus the phone timeline of that very audio.

:func:`speak` ``(text, voice="en", rate=175, pitch=50, ...) -> Speech`` synthesises ``text``
with the libespeak-ng bundled by the ``espeakng-loader`` wheel and returns float32 samples at
espeak's rate (22050 Hz), the phones and the words. Phone times come from espeak's own
phoneme events, whose sample positions index the audio actually produced, so audio and phones
agree by construction. A phone lasts until the next phoneme event (a phone or a pause);
pauses are gaps between phones. Stress marks are taken off the IPA into ``Phone.stress``.

Synthesis runs in a small host process (:mod:`facts.synth.espeak_host`) that forks a fresh
copy of an initialised library for every utterance, because libespeak-ng carries state from
one utterance to the next: this way the same call always gives the same bytes. One host per
process, started on first use and ended at exit or by :func:`close_host` (process-pool
workers, which skip ``atexit``, call it from a finaliser); a module lock serialises
requests, since the library is not reentrant.

Voices are espeak voice names with an optional variant (``en``, ``en+m3``, ``en+f2``); ``en``
is British English, and ``en-gb`` (any case, which espeak-ng itself does not accept as a
name) is taken to mean it. Raises :class:`~facts.toolkit.errors.MissingDependencyError` without
``espeakng-loader`` and :class:`~facts.toolkit.errors.FactsError` for an unknown voice, a
parameter out of range or a failed synthesis.
"""

from __future__ import annotations

import atexit
import json
import os
import subprocess
import sys
import threading
import unicodedata
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from facts.toolkit.errors import FactsError, MissingDependencyError

_HOST_SCRIPT = Path(__file__).resolve().with_name("espeak_host.py")
_EVENT_WORD = 1
_EVENT_PHONEME = 7
STRESS_MARKS = {"ˈ": 1, "ˌ": 2}
#: espeak's own parameter ranges (speak_lib.h).
RATE_RANGE = (80, 450)
PITCH_RANGE = (0, 100)
#: Language codes whose espeak-ng voice file has another name.
VOICE_ALIASES = {"en-gb": "en", "en-uk": "en"}


@dataclass(frozen=True)
class Phone:
    """One phone: ``[start_s, end_s)`` in the audio, its espeak IPA without stress marks,
    ``stress`` (0 none, 1 primary, 2 secondary) and the index of its word (-1: none)."""

    start_s: float
    end_s: float
    ipa: str
    stress: int = 0
    word: int = -1


@dataclass(frozen=True)
class Word:
    """One word of the text and the span of its phones."""

    start_s: float
    end_s: float
    text: str


@dataclass(frozen=True, eq=False)
class Speech:
    """Mono float32 ``samples`` in [-1, 1] at ``rate`` Hz, with its ``phones`` and ``words``."""

    samples: np.ndarray
    rate: int
    phones: tuple[Phone, ...]
    words: tuple[Word, ...]
    text: str

    @property
    def duration(self) -> float:
        """Length of the audio in seconds."""
        return len(self.samples) / self.rate

    def padded(self, lead_s: float, tail_s: float) -> "Speech":
        """The same speech with ``lead_s`` seconds of silence before it and ``tail_s`` after."""
        lead, tail = int(round(lead_s * self.rate)), int(round(tail_s * self.rate))
        if lead < 0 or tail < 0:
            raise FactsError(f"padding must not be negative, got {lead_s}, {tail_s}")
        shift = lead / self.rate
        samples = np.concatenate([np.zeros(lead, np.float32), self.samples, np.zeros(tail, np.float32)])
        phones = tuple(replace(p, start_s=p.start_s + shift, end_s=p.end_s + shift) for p in self.phones)
        words = tuple(replace(w, start_s=w.start_s + shift, end_s=w.end_s + shift) for w in self.words)
        return Speech(samples, self.rate, phones, words, self.text)


class _Host:
    """The host process of this Python process (see module docstring)."""

    def __init__(self) -> None:
        try:
            import espeakng_loader
        except ImportError:
            raise MissingDependencyError("espeakng-loader", "speech synthesis", extra="speech") from None
        self.pid = os.getpid()
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-I",
                str(_HOST_SCRIPT),
                espeakng_loader.get_library_path(),
                espeakng_loader.get_data_path(),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
        )
        hello = self._header()
        if not hello.get("ok"):
            self.close()
            raise FactsError(f"cannot start espeak-ng: {hello.get('error')}")
        self.rate = int(hello["rate"])

    def _header(self) -> dict[str, object]:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            code = self.proc.wait()
            raise FactsError(f"the espeak-ng host process exited (status {code})")
        return json.loads(line)

    def request(self, **params: object) -> tuple[np.ndarray, int, list[list[object]]]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        try:
            self.proc.stdin.write(json.dumps(params).encode() + b"\n")
            self.proc.stdin.flush()
        except BrokenPipeError:
            raise FactsError("the espeak-ng host process is gone") from None
        head = self._header()
        if not head.get("ok"):
            raise FactsError(f"espeak-ng: {head.get('error')}")
        n = int(head["n_bytes"])
        raw = self.proc.stdout.read(n)
        if len(raw) != n:
            raise FactsError("the espeak-ng host process sent truncated audio")
        samples = np.frombuffer(raw, dtype=np.int16).astype(np.float32) / 32768.0
        return samples, int(head["rate"]), head["events"]

    def close(self) -> None:
        if self.proc.poll() is None:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()


_LOCK = threading.Lock()
_HOST: _Host | None = None


def _host() -> _Host:
    global _HOST
    # a forked child (a process pool worker) must not share its parent's pipes
    if _HOST is None or _HOST.pid != os.getpid() or _HOST.proc.poll() is not None:
        _HOST = _Host()
    return _HOST


@atexit.register
def close_host() -> None:
    """End this process's host process, if it has one (also run at exit)."""
    global _HOST
    with _LOCK:
        if _HOST is not None and _HOST.pid == os.getpid():
            _HOST.close()
        _HOST = None


def _check_range(name: str, value: int, lo: int, hi: int) -> int:
    if not lo <= int(value) <= hi:
        raise FactsError(f"espeak {name} must be in {lo}..{hi}, got {value}")
    return int(value)


def _split_stress(ipa: str) -> tuple[str, int]:
    stress = 0
    for mark, level in STRESS_MARKS.items():
        if mark in ipa:
            stress = stress or level
            ipa = ipa.replace(mark, "")
    return ipa, stress


def _word_text(text: str, pos: int) -> str:
    """The word starting at 1-based character ``pos``: up to the next space, without the
    punctuation around it (espeak's own word lengths are unreliable next to curly quotes)."""
    rest = text[pos - 1 :].split(maxsplit=1)
    word = rest[0] if rest else ""
    punctuation = "".join(c for c in set(word) if unicodedata.category(c).startswith("P"))
    return word.strip(punctuation)


def timeline(
    events: list[list[object]], n_samples: int, rate: int, text: str
) -> tuple[tuple[Phone, ...], tuple[Word, ...]]:
    """Phones and words from espeak's event list (type, text position, length, sample, payload).

    A phone ends where the next phoneme event (phone or pause) starts, the last at the end of
    the audio; zero-length phones are dropped. A word is the span of the phones espeak
    reported at its text position (a phone reported at an earlier word than the phone before
    it stays in the later word), and its text the text there (see :func:`_word_text`).
    """
    word_at: dict[int, tuple[int, str]] = {}
    phone_events = []
    for etype, pos, length, sample, payload in events:
        if etype == _EVENT_WORD and pos not in word_at:
            word_at[int(pos)] = (len(word_at), _word_text(text, int(pos)))
        elif etype == _EVENT_PHONEME:
            phone_events.append((int(sample), int(pos), str(payload)))
    phones: list[Phone] = []
    latest = -1
    for k, (sample, pos, name) in enumerate(phone_events):
        if not name:
            continue
        end = phone_events[k + 1][0] if k + 1 < len(phone_events) else n_samples
        if end <= sample:
            continue
        ipa, stress = _split_stress(name)
        word = word_at.get(pos, (-1, ""))[0]
        # A number's phones come tagged with alternating text positions ("12345" speaks
        # as words at 0, 1, 0, 1); words never go back in time, so a phone stays in the
        # latest word, which keeps word spans in order and apart.
        if 0 <= word < latest:
            word = latest
        latest = max(latest, word)
        phones.append(Phone(sample / rate, end / rate, ipa, stress, word))
    by_word: dict[int, list[Phone]] = {}
    for p in phones:
        by_word.setdefault(p.word, []).append(p)
    words: list[Word] = []
    renumber: dict[int, int] = {}
    for index, wtext in sorted(word_at.values()):
        if index in by_word:
            renumber[index] = len(words)
            words.append(Word(by_word[index][0].start_s, by_word[index][-1].end_s, wtext))
    phones = [replace(p, word=renumber.get(p.word, -1)) for p in phones]
    return tuple(phones), tuple(words)


def speak(
    text: str,
    voice: str = "en",
    rate: int = 175,
    pitch: int = 50,
    pitch_range: int = 50,
    volume: int = 100,
) -> Speech:
    """Synthesise ``text``; return its audio and its phone and word timelines.

    ``rate`` is words per minute (80..450), ``pitch`` and ``pitch_range`` 0..100 (espeak's
    scale, 50 = the voice's default), ``volume`` 0..200. Deterministic: the same arguments
    give the same samples, whatever was spoken before.
    """
    if not text.strip():
        raise FactsError("nothing to speak: the text is empty")
    base, plus, variant = voice.partition("+")
    params = {
        "text": text,
        "voice": VOICE_ALIASES.get(base.lower(), base) + plus + variant,
        "rate": _check_range("rate", rate, *RATE_RANGE),
        "pitch": _check_range("pitch", pitch, *PITCH_RANGE),
        "range": _check_range("pitch range", pitch_range, *PITCH_RANGE),
        "volume": _check_range("volume", volume, 0, 200),
    }
    with _LOCK:
        samples, sr, events = _host().request(**params)
    phones, words = timeline(events, len(samples), sr, text)
    if not phones:
        raise FactsError(f"espeak-ng produced no phones for {text!r}")
    return Speech(samples=samples, rate=sr, phones=phones, words=words, text=text)
