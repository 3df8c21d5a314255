"""Build the synthetic paired corpus: every sentence in every (actor, emotion) style.

:func:`build_corpus` ``(out_dir, actors=3, emotions=("neutral", "happy", "sad"), minutes=2,
sentences=None, seed=0, styles="expressive") -> Path`` writes, atomically (a temporary folder renamed at the end)::

    out_dir/manifest.csv        one row per take (facts.manifest): take, animation, audio,
                                textgrid, aligned (where `facts align --manifest` writes),
                                warp, transcript, sentence, pair_group, actor, emotion
    out_dir/corpus.json         schema facts.synth-corpus v2: options (with the style set,
                                ``styles``: expressive or classic, see
                                :mod:`facts.synth.styles`), actors, emotions, sentences
                                and the total duration
    out_dir/takes/<take>.csv    Live Link Face CSV, ARKit-52 + head/eye rotations, 60 Hz
    out_dir/takes/<take>.wav    16 kHz mono PCM16 speech (espeak-ng, resampled from 22050 Hz),
                                with ``LEAD_S`` and ``TAIL_S`` of silence around it
    out_dir/takes/<take>.TextGrid   ground truth: "phones" tier of inventory tokens, "words" tier
    out_dir/takes/<take>.warp.npz   take time -> canonical time (facts.synth.timewarp)

Pairing: each sentence is first spoken in a canonical voice (``CANONICAL_VOICE``), the
reference timeline. Each style then re-synthesises it with its own voice, rate and pitch, so
the audio is natural speech, and the same phones arrive at other times; the take's phones,
animation and TextGrid all follow that take's audio. The warp through matching phone
boundaries maps every frame of every take onto canonical time, so any take's true version in
any other style exists (same ``pair_group``) and frames correspond one to one through the
warps (:func:`facts.synth.timewarp.corresponding_frames`). Non-speech motion is planned per
(sentence, actor) in canonical time, so an actor's emotions share blinks and glances.

``minutes`` sets the corpus length: sentences are added (pangrams first, see
:mod:`facts.synth.sentences`) until the estimated total of all takes reaches it;
``sentences`` instead fixes the sentence count. The same arguments give the same bytes; takes
are rendered in a process pool (``workers``) when there are several sentences, with identical
output. Raises :class:`~facts.toolkit.errors.FactsError` for bad options or an existing
``out_dir`` without ``overwrite``.

:func:`read_corpus_info` reads ``corpus.json`` back (refusing another schema or an unknown
version with :class:`~facts.toolkit.errors.FormatError`); :func:`rerender_take` renders one
take again, optionally with the motion plan of another take of its sentence (the ideal
output of a transfer that keeps the performance's blinks and glances, for benchmarks).
"""

from __future__ import annotations

import json
import multiprocessing
import multiprocessing.util
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from facts.phonemes.textgrid import Interval, TextGrid, write_textgrid
from facts.toolkit.atomic import atomic_dir, atomic_file
from facts.toolkit.clip import Clip
from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.formats import write_clip
from facts.toolkit.json_input import read_json
from facts.toolkit.manifest import write_manifest
from facts.toolkit.progress import Progress
from facts.toolkit.resample import resample_audio
from facts.toolkit.wav import write_wav

from .animate import CONTROL_NAMES, FPS, render_take
from .espeak import PITCH_RANGE, RATE_RANGE, Speech, close_host, speak
from .motion import MotionPlan, plan_motion
from .phonemap import PhoneMapper, default_mapper, tokens_for_phones
from .sentences import choose_sentences
from .styles import DEFAULT_STYLES, Actor, Emotion, get_emotion, make_actors
from .timewarp import Warp, build_warp, write_warp

SCHEMA = "facts.synth-corpus"
VERSION = 2  # v2: the style set ("styles") and the content-dependent style fields
AUDIO_RATE = 16000
CANONICAL_VOICE = {"voice": "en", "rate": 175, "pitch": 50}
MANIFEST = "manifest.csv"
#: Silence around each utterance, so takes start and end on a face at rest (seconds).
LEAD_S, TAIL_S = 0.3, 0.3
_MAX_SENTENCES = 100_000


@dataclass(frozen=True)
class _Task:
    index: int
    text: str
    actors: tuple[Actor, ...]
    emotions: tuple[Emotion, ...]
    seed: int
    folder: str


def _clip_int(value: float, bounds: tuple[int, int]) -> int:
    return int(min(max(round(value), bounds[0]), bounds[1]))


def style_voice(actor: Actor, emotion: Emotion) -> dict[str, object]:
    """espeak-ng arguments for an actor speaking in an emotion."""
    return {
        "voice": actor.voice,
        "rate": _clip_int(actor.rate * emotion.rate, RATE_RANGE),
        "pitch": _clip_int(actor.pitch + emotion.pitch, PITCH_RANGE),
        "pitch_range": _clip_int(50 + emotion.pitch_range, PITCH_RANGE),
        "volume": emotion.volume,
    }


def take_id(group: str, actor: Actor, emotion: Emotion) -> str:
    """The take id of a sentence group in a style (also its files' stem)."""
    return f"{group}_{actor.name}_{emotion.name}"


def _textgrid(speech: Speech, spans: list, tokens: tuple[str, ...]) -> TextGrid:
    phones = [Interval(s.start_s, s.end_s, tokens[s.token]) for s in spans]
    words = [Interval(w.start_s, w.end_s, w.text) for w in speech.words]
    return TextGrid(0.0, speech.duration, {"phones": phones, "words": words})


def _plan(canonical: Speech, actor: Actor, seed: int, index: int, actor_index: int) -> MotionPlan:
    """The motion plan of one actor's takes of sentence ``index`` (shared by its emotions)."""
    return plan_motion(canonical.duration, len(canonical.words), actor,
                       np.random.default_rng([seed, index, actor_index]))


def _render_style(text: str, group: str, canonical: Speech, actor: Actor, emotion: Emotion, plan: MotionPlan,
                  mapper: PhoneMapper) -> tuple[Speech, Warp, list, np.ndarray]:
    """One style's speech, warp to canonical time, phone spans and animation ``[frames, controls]``."""
    speech = speak(text, **style_voice(actor, emotion)).padded(LEAD_S, TAIL_S)
    warp = build_warp(speech.phones, speech.duration, canonical.phones, canonical.duration, FPS, group)
    spans = tokens_for_phones(speech.phones, mapper)
    values = render_take(spans, speech.phones, len(speech.words), mapper, warp, plan, actor, emotion)
    return speech, warp, spans, values


def _render_sentence(task: _Task) -> list[dict[str, object]]:
    """Synthesise and write every style of one sentence; return its manifest rows."""
    mapper = default_mapper()
    canonical = speak(task.text, **CANONICAL_VOICE).padded(LEAD_S, TAIL_S)
    group = f"s{task.index:04d}"
    folder = Path(task.folder)
    rows: list[dict[str, object]] = []
    for a, actor in enumerate(task.actors):
        plan = _plan(canonical, actor, task.seed, task.index, a)
        for emotion in task.emotions:
            speech, warp, spans, values = _render_style(task.text, group, canonical, actor, emotion, plan, mapper)
            tid = take_id(group, actor, emotion)
            write_clip(Clip(values, CONTROL_NAMES, FPS), folder / f"{tid}.csv", format="livelinkface")
            write_wav(folder / f"{tid}.wav", resample_audio(speech.samples, speech.rate, AUDIO_RATE), AUDIO_RATE)
            write_textgrid(folder / f"{tid}.TextGrid", _textgrid(speech, spans, mapper.inventory.tokens))
            write_warp(folder / f"{tid}.warp.npz", warp)
            rows.append(
                {
                    "take": tid,
                    "animation": f"takes/{tid}.csv",
                    "audio": f"takes/{tid}.wav",
                    "textgrid": f"takes/{tid}.TextGrid",
                    "aligned": f"aligned/{tid}.npz",
                    "warp": f"takes/{tid}.warp.npz",
                    "transcript": task.text,
                    "sentence": group,
                    "pair_group": group,
                    "actor": actor.name,
                    "emotion": emotion.name,
                    "_seconds": speech.duration,
                }
            )
    return rows


def _init_worker() -> None:
    """Pool workers exit without running ``atexit``: end their espeak host from a finaliser."""
    multiprocessing.util.Finalize(None, close_host, exitpriority=10)


def _pick_sentences(minutes: float, actors: list[Actor], emotions: list[Emotion], seed: int) -> list[str]:
    """Sentences until the estimated total duration of all their takes reaches ``minutes``."""
    target = minutes * 60.0
    # an utterance's length scales roughly inversely with the speech rate
    factor = sum(CANONICAL_VOICE["rate"] / style_voice(a, e)["rate"] for a in actors for e in emotions)
    chosen: list[str] = []
    total = 0.0
    batch = 64
    while total < target:
        if len(chosen) >= _MAX_SENTENCES:
            raise FactsError(f"--minutes {minutes:g} needs more than {_MAX_SENTENCES} sentences")
        more = choose_sentences(len(chosen) + batch, seed)[len(chosen):]
        for text in more:
            chosen.append(text)
            total += (speak(text, **CANONICAL_VOICE).duration + LEAD_S + TAIL_S) * factor
            if total >= target:
                break
    return chosen


def build_corpus(
    out_dir: str | os.PathLike[str],
    actors: int = 3,
    emotions: tuple[str, ...] | list[str] = ("neutral", "happy", "sad"),
    minutes: float | None = 2.0,
    sentences: int | None = None,
    seed: int = 0,
    workers: int = 1,
    overwrite: bool = False,
    texts: list[str] | tuple[str, ...] | None = None,
    styles: str = DEFAULT_STYLES,
) -> Path:
    """Write the corpus to ``out_dir`` (see the module docstring); return the manifest path.

    ``texts`` gives the sentences to speak; otherwise give ``sentences`` to fix how many
    are drawn from :mod:`facts.synth.sentences` (then ``minutes`` is ignored), else
    ``minutes`` of takes in all. ``workers`` > 1 renders sentences in that many spawned
    processes (capped by the sentence count; `facts synth` uses the CPU count); the output
    does not depend on it. ``styles`` names the style set (:data:`facts.synth.styles.STYLE_SETS`).
    """
    emotion_list = [get_emotion(e, styles) for e in emotions]
    if not emotion_list or len({e.name for e in emotion_list}) != len(emotion_list):
        raise FactsError(f"emotions must be distinct and at least one, got {list(emotions)}")
    cast = make_actors(actors, seed, styles)
    if texts is not None:
        texts = [t.strip() for t in texts if t.strip()]
        if not texts:
            raise FactsError("no sentences to speak: the text list is empty")
    elif sentences is not None:
        if sentences < 1:
            raise FactsError(f"at least one sentence is needed, got {sentences}")
        texts = choose_sentences(sentences, seed)
    else:
        if minutes is None or not minutes > 0:
            raise FactsError(f"--minutes must be a positive number, got {minutes}")
        texts = _pick_sentences(minutes, cast, emotion_list, seed)
    n_styles = len(cast) * len(emotion_list)
    out = Path(out_dir)
    with atomic_dir(out, overwrite=overwrite) as tmp:
        folder = tmp / "takes"
        folder.mkdir()
        tasks = [_Task(i, t, tuple(cast), tuple(emotion_list), seed, str(folder)) for i, t in enumerate(texts)]
        if workers < 1:
            raise FactsError(f"workers must be at least 1, got {workers}")
        n_workers = min(workers, len(tasks))
        results: list[list[dict[str, object]]] = []
        with Progress(len(tasks) * n_styles, desc="synth", unit="takes") as bar:
            if n_workers == 1:
                for task in tasks:
                    results.append(_render_sentence(task))
                    bar.update(n_styles)
            else:
                with multiprocessing.get_context("spawn").Pool(n_workers, initializer=_init_worker) as pool:
                    for rows in pool.imap(_render_sentence, tasks):
                        results.append(rows)
                        bar.update(n_styles)
                    pool.close()
                    pool.join()
        rows = [r for group in results for r in group]
        seconds = sum(float(r.pop("_seconds")) for r in rows)
        manifest = write_manifest(tmp / MANIFEST, rows)
        info = {
            "schema": SCHEMA,
            "version": VERSION,
            "seed": seed,
            "styles": styles,
            "fps": FPS,
            "audio_rate": AUDIO_RATE,
            "canonical_voice": CANONICAL_VOICE,
            "takes": len(rows),
            "seconds": round(seconds, 3),
            "actors": [asdict(a) for a in cast],
            "emotions": [asdict(e) for e in emotion_list],
            "sentences": [{"pair_group": f"s{i:04d}", "text": t} for i, t in enumerate(texts)],
        }
        with atomic_file(tmp / "corpus.json") as f:
            f.write_text(json.dumps(info, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    return out / manifest.name


@dataclass(frozen=True)
class CorpusInfo:
    """What ``corpus.json`` records: the seed, the style set's actors and emotions, the sentences."""

    seed: int
    styles: str
    actors: tuple[Actor, ...]
    emotions: tuple[Emotion, ...]
    sentences: dict[str, str]  # pair group -> text


KNOWN_VERSIONS = (VERSION,)


def read_corpus_info(corpus_dir: str | os.PathLike[str]) -> CorpusInfo:
    """Read ``corpus_dir/corpus.json``; :class:`FormatError` for another schema, an unknown version or bad fields."""
    path = Path(corpus_dir) / "corpus.json"
    if not path.is_file():
        raise FactsError(f"{path}: no such file (is {corpus_dir} a folder written by facts synth?)")
    doc = read_json(path, "corpus description")
    found = doc.get("schema") if isinstance(doc, dict) else None
    if found != SCHEMA:
        raise FormatError(path, f"not a {SCHEMA} file (schema {found!r})")
    if doc.get("version") not in KNOWN_VERSIONS:
        raise FormatError(path, f"{SCHEMA} version {doc.get('version')!r} is not known to this facts "
                                f"(known: {', '.join(map(str, KNOWN_VERSIONS))})")
    try:
        actors = tuple(Actor(**a) for a in doc["actors"])
        emotions = tuple(Emotion(**{**e, "offsets": tuple((str(n), float(v)) for n, v in e["offsets"])})
                         for e in doc["emotions"])
        sentences = {str(s["pair_group"]): str(s["text"]) for s in doc["sentences"]}
        return CorpusInfo(int(doc["seed"]), str(doc["styles"]), actors, emotions, sentences)
    except (KeyError, TypeError, ValueError) as exc:
        raise FormatError(path, f"bad or missing field: {exc!r}") from None


def _style_of(info: CorpusInfo, take: str) -> tuple[str, int, Emotion]:
    group = take.split("_", 1)[0]
    for a, actor in enumerate(info.actors):
        for emotion in info.emotions:
            if group in info.sentences and take_id(group, actor, emotion) == take:
                return group, a, emotion
    raise FactsError(f"take {take!r} is not in this corpus (takes are <pair group>_<actor>_<emotion>)")


def rerender_take(corpus_dir: str | os.PathLike[str], take: str, plan_of: str | None = None) -> np.ndarray:
    """Render ``take`` of a corpus again, ``[frames, len(CONTROL_NAMES)]`` (the values ``build_corpus`` wrote).

    With ``plan_of`` (another take of the same sentence) the non-speech motion (blinks, glances,
    brow choices, head) comes from that take's motion plan instead of the take's own: the style
    of ``take`` performed with the random events of ``plan_of``. That is the ideal output of a
    transfer from ``plan_of``'s style to ``take``'s that keeps the performance's events.
    Raises :class:`FactsError` for a take not in the corpus or of another sentence.
    """
    info = read_corpus_info(corpus_dir)
    group, a, emotion = _style_of(info, take)
    plan_actor = a
    if plan_of is not None:
        other_group, plan_actor, _ = _style_of(info, plan_of)
        if other_group != group:
            raise FactsError(f"plan_of take {plan_of!r} is of sentence {other_group}, not {group} like {take!r}")
    text = info.sentences[group]
    canonical = speak(text, **CANONICAL_VOICE).padded(LEAD_S, TAIL_S)
    actor = info.actors[a]
    # the plan's random stream is the plan actor's; its blink rate and habits are this take's actor's
    plan = _plan(canonical, actor, info.seed, int(group[1:]), plan_actor)
    return _render_style(text, group, canonical, actor, emotion, plan, default_mapper())[3]
