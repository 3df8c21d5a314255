"""A ctypes binding of libespeak-ng, and the host process that runs it (standard library only).

:class:`Engine` drives the library in the calling process: ``espeak_Initialize`` in
synchronous mode with phoneme events in IPA, ``espeak_SetSynthCallback``,
``espeak_SetVoiceByName`` and ``espeak_SetParameter`` (rate, pitch, range, volume, word gap),
then ``espeak_Synth``; :meth:`Engine.synthesize` returns the 16-bit samples and the event list
(type, text position, length, sample position, payload) exactly as the library reported them.

Why a host process: libespeak-ng keeps synthesis state in globals that survive between
utterances (pitch flutter and filter memories), so the same sentence spoken twice in one
process differs by a few samples in length and in every byte of audio after the first call.
Run as a script (``python espeak_host.py LIBRARY DATA``), this module initialises the library
once and then, for each JSON request line on standard input, forks a child that synthesises
from that pristine state and writes the answer (one JSON header line, then the raw samples) to
standard output. Every utterance is therefore the first one its process ever spoke: the same
request gives the same bytes whatever was spoken before. The noise generator that breathy
voices (``en+f2`` and other female variants) use is reseeded before every utterance
(``espeak_ng_SetRandSeed``), so those bytes do not depend on the process either. Where ``os.fork`` does not exist the
host synthesises in-process (correct audio, but bytes then depend on the request history).

This file imports nothing but the standard library so the host starts fast and stays
single-threaded, which is what makes forking it safe. Failures raise :class:`EspeakFailure`
(in-process) or come back as ``{"ok": false, "error": ...}`` (host).
"""

from __future__ import annotations

import ctypes
import json
import os
import sys

AUDIO_OUTPUT_SYNCHRONOUS = 2
INITIALIZE_PHONEME_EVENTS = 0x0001
INITIALIZE_PHONEME_IPA = 0x0002
INITIALIZE_DONT_EXIT = 0x8000
EVENT_LIST_TERMINATED = 0
EVENT_PHONEME = 7
POS_CHARACTER = 1
CHARS_UTF8 = 1
PARAMETERS = {"rate": 1, "volume": 2, "pitch": 3, "range": 4, "word_gap": 7}
EE_OK = 0
RANDOM_SEED = 1


class EspeakFailure(RuntimeError):
    """libespeak-ng refused a call; the message names the call and its status."""


class _EventId(ctypes.Union):
    _fields_ = [("number", ctypes.c_int), ("name", ctypes.c_char_p), ("string", ctypes.c_char * 8)]


class _Event(ctypes.Structure):
    # espeak_EVENT from speak_lib.h (API revision 12)
    _fields_ = [
        ("type", ctypes.c_int),
        ("unique_identifier", ctypes.c_uint),
        ("text_position", ctypes.c_int),
        ("length", ctypes.c_int),
        ("audio_position", ctypes.c_int),
        ("sample", ctypes.c_int),
        ("user_data", ctypes.c_void_p),
        ("id", _EventId),
    ]


_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.POINTER(_Event))


class Engine:
    """libespeak-ng loaded and initialised in this process (not reentrant: one caller at a time)."""

    def __init__(self, library: str, data: str) -> None:
        try:
            lib = ctypes.CDLL(library)
        except OSError as e:
            raise EspeakFailure(f"cannot load libespeak-ng from {library} ({e})") from None
        lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
        lib.espeak_Initialize.restype = ctypes.c_int
        lib.espeak_SetSynthCallback.argtypes = [_CALLBACK]
        lib.espeak_SetSynthCallback.restype = None
        lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        lib.espeak_SetVoiceByName.restype = ctypes.c_int
        lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        lib.espeak_SetParameter.restype = ctypes.c_int
        lib.espeak_Synth.argtypes = [
            ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int,
            ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p,
        ]
        lib.espeak_Synth.restype = ctypes.c_int
        lib.espeak_Synchronize.restype = ctypes.c_int
        # breathy voices draw noise from espeak's generator, seeded per utterance below
        self._seed = getattr(lib, "espeak_ng_SetRandSeed", None)
        if self._seed is not None:
            self._seed.argtypes = [ctypes.c_long]
            self._seed.restype = None
        options = INITIALIZE_PHONEME_EVENTS | INITIALIZE_PHONEME_IPA | INITIALIZE_DONT_EXIT
        rate = lib.espeak_Initialize(AUDIO_OUTPUT_SYNCHRONOUS, 0, data.encode(), options)
        if rate <= 0:
            raise EspeakFailure(f"espeak_Initialize failed with data at {data} (status {rate})")
        self.lib = lib
        self.sample_rate = int(rate)
        self._chunks: list[bytes] = []
        self._events: list[list[object]] = []
        self._error: str | None = None
        # keep a reference: the library calls back through this object
        self._callback = _CALLBACK(self._on_audio)
        lib.espeak_SetSynthCallback(self._callback)

    def _on_audio(self, wav: object, n: int, events: object) -> int:
        try:
            if wav and n > 0:
                self._chunks.append(ctypes.string_at(wav, n * 2))
            i = 0
            while events[i].type != EVENT_LIST_TERMINATED:
                ev = events[i]
                if ev.type == EVENT_PHONEME:
                    raw = bytes(ev.id.string)
                    try:
                        payload: object = raw.decode("utf-8")
                    except UnicodeDecodeError:
                        self._error = f"phoneme name {raw!r} is not UTF-8 (truncated at 8 bytes?)"
                        return 1
                else:
                    payload = int(ev.id.number)
                self._events.append([int(ev.type), int(ev.text_position), int(ev.length), int(ev.sample), payload])
                i += 1
        except Exception as e:  # an exception must not unwind through C
            self._error = f"callback failed: {e}"
            return 1
        return 0

    def synthesize(
        self,
        text: str,
        voice: str,
        rate: int,
        pitch: int,
        range: int = 50,
        volume: int = 100,
        word_gap: int = 0,
    ) -> dict[str, object]:
        """Speak ``text``; return ``{"rate", "samples" (int16 bytes), "events"}``."""
        status = self.lib.espeak_SetVoiceByName(voice.encode())
        if status != EE_OK:
            raise EspeakFailure(f"espeak voice {voice!r} not found (status {status})")
        for name, value in (("rate", rate), ("pitch", pitch), ("range", range), ("volume", volume),
                            ("word_gap", word_gap)):
            status = self.lib.espeak_SetParameter(PARAMETERS[name], int(value), 0)
            if status != EE_OK:
                raise EspeakFailure(f"espeak refused {name}={value} (status {status})")
        self._chunks, self._events, self._error = [], [], None
        if self._seed is not None:
            self._seed(RANDOM_SEED)
        data = text.encode("utf-8")
        status = self.lib.espeak_Synth(data, len(data) + 1, 0, POS_CHARACTER, 0, CHARS_UTF8, None, None)
        self.lib.espeak_Synchronize()
        if self._error is not None:
            raise EspeakFailure(self._error)
        if status != EE_OK:
            raise EspeakFailure(f"espeak_Synth failed (status {status})")
        return {"rate": self.sample_rate, "samples": b"".join(self._chunks), "events": self._events}


def _answer(out: object, engine: Engine, request: dict[str, object]) -> None:
    try:
        result = engine.synthesize(**request)
        samples = result.pop("samples")
        header = {"ok": True, "n_bytes": len(samples), **result}
        out.write(json.dumps(header).encode() + b"\n" + samples)
    except Exception as e:
        out.write(json.dumps({"ok": False, "error": str(e)}).encode() + b"\n")
    out.flush()


def main(argv: list[str]) -> int:
    """Serve synthesis requests (JSON lines on stdin) until stdin closes."""
    if len(argv) != 3:
        print("usage: espeak_host.py LIBRARY DATA", file=sys.stderr)
        return 2
    out = sys.stdout.buffer
    try:
        engine = Engine(argv[1], argv[2])
    except EspeakFailure as e:
        out.write(json.dumps({"ok": False, "error": str(e)}).encode() + b"\n")
        out.flush()
        return 1
    out.write(json.dumps({"ok": True, "rate": engine.sample_rate, "fork": hasattr(os, "fork")}).encode() + b"\n")
    out.flush()
    for line in sys.stdin.buffer:
        if not line.strip():
            continue
        request = json.loads(line)
        if not hasattr(os, "fork"):
            _answer(out, engine, request)
            continue
        pid = os.fork()
        if pid == 0:
            code = 0
            try:
                _answer(out, engine, request)
            except BaseException:
                code = 1
            os._exit(code)
        _, status = os.waitpid(pid, 0)
        if status != 0:
            out.write(json.dumps({"ok": False, "error": f"synthesis process died (status {status})"}).encode() + b"\n")
            out.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
