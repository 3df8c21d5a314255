"""Emotions and actors: the style axes of the synthetic corpus, in two style sets.

An :class:`Emotion` changes the face statically (``offsets``: ARKit shapes held through the
take, such as a smile or raised inner brows) and dynamically (jaw and lip amplitude,
articulation crispness, head energy, blink rate, brow emphasis) and changes the voice (rate,
pitch, pitch range, volume). An :class:`Actor` has a voice (an espeak-ng voice variant, rate
and pitch) and habits: an asymmetric smile, a habitual brow raise, a blink rate, a head-nod
habit, head energy, a mouth pulled to one side, and wider or narrower articulation.

Two style sets exist (``STYLE_SETS``; ``DEFAULT_STYLES`` first):

- ``expressive`` (the default): styles that depend on the content, so that no constant
  offset reproduces them. Emotions scale articulation (sad jaw and lips x0.7, angry x1.3) and
  change its timing (anger sharper onsets; sadness lagged and smoothed transitions); the smile
  gives way fully to rounding and to bilabial closures; blinks and brow emphasis change timing
  and length with the emotion (sad blinks late and slow, angry brows lead the stressed
  vowel). Actors add habits tied to phone classes: a lower lip that drops only on open vowels
  and a corner pull to one side only on stressed vowels.
- ``classic``: the first version's styles, mostly constant offsets plus amplitude changes
  (the same bytes as before the expressive set existed).

Styles never stop speech from reading: they are added before the bilabial closure constraint
(:mod:`facts.synth.coarticulation`). :func:`get_emotion` and :func:`make_actors` take the set's
name; :func:`make_actors` returns the five hand-written actors first, then seeded random ones
for larger casts. Raises :class:`~facts.toolkit.errors.FactsError` for an unknown emotion or
style set, or a bad count.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from facts.toolkit.errors import FactsError


@dataclass(frozen=True)
class Emotion:
    """An emotion's face and voice changes (multipliers are 1 for neutral)."""

    name: str
    offsets: tuple[tuple[str, float], ...] = ()
    jaw: float = 1.0
    lips: float = 1.0
    crispness: float = 1.0
    head_energy: float = 1.0
    head_pitch: float = 0.0
    blink_rate: float = 1.0
    brow_emphasis: float = 1.0
    rate: float = 1.0
    pitch: int = 0
    pitch_range: int = 0
    volume: int = 100
    # content-dependent dynamics (the expressive set); the defaults are the classic behaviour
    smile_yield: float = 0.7  # share of the smile that gives way to lip rounding
    smile_closure_yield: float = 0.0  # share of the smile that gives way around p b m
    lag_s: float = 0.0  # articulation follows the phones this much later
    smoothing_s: float = 0.0  # time constant of extra (zero-phase) smoothing of articulation
    blink_lag_s: float = 0.0  # blinks come this much after the planned moment
    blink_length: float = 1.0  # blink duration multiplier
    brow_lead_s: float = 0.0  # brow emphasis starts this much earlier before the stressed vowel
    brow_decay: float = 1.0  # brow emphasis decay-time multiplier
    brow_words: float = 1.0  # multiplier of the share of stressed words with brow emphasis


CLASSIC_EMOTIONS: dict[str, Emotion] = {
    "neutral": Emotion("neutral"),
    "happy": Emotion(
        "happy",
        offsets=(
            ("mouthSmileLeft", 0.45), ("mouthSmileRight", 0.45), ("cheekSquintLeft", 0.30),
            ("cheekSquintRight", 0.30), ("eyeSquintLeft", 0.15), ("eyeSquintRight", 0.15),
            ("mouthDimpleLeft", 0.08), ("mouthDimpleRight", 0.08), ("browOuterUpLeft", 0.06),
            ("browOuterUpRight", 0.06),
        ),
        jaw=1.08, lips=1.05, crispness=1.1, head_energy=1.3, head_pitch=-0.02, blink_rate=1.1,
        brow_emphasis=1.2, rate=1.08, pitch=10, pitch_range=15,
    ),
    "sad": Emotion(
        "sad",
        offsets=(
            ("mouthFrownLeft", 0.40), ("mouthFrownRight", 0.40), ("browInnerUp", 0.45),
            ("mouthShrugLower", 0.12), ("eyeLookDownLeft", 0.12), ("eyeLookDownRight", 0.12),
            ("eyeBlinkLeft", 0.12), ("eyeBlinkRight", 0.12), ("browDownLeft", 0.05), ("browDownRight", 0.05),
        ),
        jaw=0.8, lips=0.85, crispness=0.8, head_energy=0.55, head_pitch=0.06, blink_rate=0.75,
        brow_emphasis=0.6, rate=0.84, pitch=-10, pitch_range=-20, volume=85,
    ),
    "angry": Emotion(
        "angry",
        offsets=(
            ("browDownLeft", 0.55), ("browDownRight", 0.55), ("noseSneerLeft", 0.25),
            ("noseSneerRight", 0.25), ("eyeSquintLeft", 0.25), ("eyeSquintRight", 0.25),
            ("mouthStretchLeft", 0.10), ("mouthStretchRight", 0.10), ("cheekSquintLeft", 0.10),
            ("cheekSquintRight", 0.10),
        ),
        jaw=1.15, lips=1.1, crispness=1.3, head_energy=1.45, head_pitch=0.03, blink_rate=0.9,
        brow_emphasis=-1.0, rate=1.12, pitch=6, pitch_range=25, volume=125,
    ),
}


@dataclass(frozen=True)
class Actor:
    """An actor's voice and facial habits."""

    name: str
    voice: str
    rate: int
    pitch: int
    articulation: float = 1.0
    smile_asymmetry: float = 0.0
    brow_habit: float = 0.2
    brow_base: float = 0.0
    blinks_per_minute: float = 15.0
    nod_habit: float = 0.2
    head_energy: float = 1.0
    mouth_side: float = 0.0
    head_roll: float = 0.0
    # phone-class habits (the expressive set)
    open_vowel_drop: float = 0.0  # extra lower-lip drop on open vowels only
    stress_pull: float = 0.0  # corner pull on stressed vowels only: > 0 left corner, < 0 right


CLASSIC_ACTORS: tuple[Actor, ...] = (
    Actor("ava", "en+f2", 170, 62, articulation=1.12, smile_asymmetry=0.35, brow_habit=0.15,
          blinks_per_minute=17, nod_habit=0.1, head_energy=1.0),
    Actor("ben", "en+m3", 160, 40, articulation=0.9, brow_habit=0.7, brow_base=0.12,
          blinks_per_minute=10, nod_habit=0.8, head_energy=0.8),
    Actor("cara", "en+f4", 185, 55, articulation=1.0, smile_asymmetry=-0.2, brow_habit=0.25,
          blinks_per_minute=26, nod_habit=0.2, head_energy=1.3, mouth_side=0.06, head_roll=0.04),
    Actor("dev", "en+m7", 175, 48, articulation=1.06, smile_asymmetry=0.1, brow_habit=0.3,
          blinks_per_minute=14, nod_habit=0.4, head_energy=1.1),
    Actor("emil", "en+m1", 150, 45, articulation=0.95, smile_asymmetry=-0.1, brow_habit=0.45,
          brow_base=0.05, blinks_per_minute=20, nod_habit=0.3, head_energy=0.7, head_roll=-0.03),
)
_VOICES = ("en+m2", "en+m4", "en+m5", "en+m6", "en+m8", "en+f1", "en+f3", "en+f5")

_C = CLASSIC_EMOTIONS
#: The expressive set: the classic expressions, with content-dependent dynamics on top.
EMOTIONS: dict[str, Emotion] = {
    "neutral": replace(_C["neutral"], smile_yield=1.0, smile_closure_yield=1.0),
    "happy": replace(
        _C["happy"], jaw=1.1, lips=1.12, crispness=1.15, smile_yield=1.0, smile_closure_yield=1.0,
        blink_length=0.85, brow_lead_s=0.06, brow_decay=0.8, brow_words=1.8,
    ),
    "sad": replace(
        _C["sad"], jaw=0.7, lips=0.7, crispness=0.55, lag_s=0.05, smoothing_s=0.035, smile_yield=1.0,
        smile_closure_yield=1.0, blink_lag_s=0.15, blink_length=1.9, brow_emphasis=0.8, brow_lead_s=-0.12,
        brow_decay=2.2, brow_words=1.5,
    ),
    "angry": replace(
        _C["angry"], jaw=1.3, lips=1.3, crispness=1.8, lag_s=-0.015, smile_yield=1.0, smile_closure_yield=1.0,
        blink_lag_s=-0.05, blink_length=0.7, brow_emphasis=-1.4, brow_lead_s=0.1, brow_decay=0.6, brow_words=1.8,
    ),
}
#: The hand-written actors of the expressive set: the classic ones with phone-class habits.
ACTORS: tuple[Actor, ...] = tuple(
    replace(a, open_vowel_drop=drop, stress_pull=pull)
    for a, (drop, pull) in zip(CLASSIC_ACTORS, ((0.30, 0.35), (0.0, -0.30), (0.22, 0.0), (0.12, 0.25), (0.35, -0.2)))
)
#: Style set name -> (emotions, hand-written actors, whether actors get phone-class habits).
STYLE_SETS: dict[str, tuple[dict[str, Emotion], tuple[Actor, ...], bool]] = {
    "expressive": (EMOTIONS, ACTORS, True),
    "classic": (CLASSIC_EMOTIONS, CLASSIC_ACTORS, False),
}
DEFAULT_STYLES = "expressive"


def _style_set(styles: str) -> tuple[dict[str, Emotion], tuple[Actor, ...], bool]:
    try:
        return STYLE_SETS[styles]
    except KeyError:
        raise FactsError(f"unknown style set {styles!r}; known: {', '.join(STYLE_SETS)}") from None


def get_emotion(name: str, styles: str = DEFAULT_STYLES) -> Emotion:
    """The emotion called ``name`` in style set ``styles``; :class:`FactsError` listing the known ones."""
    emotions = _style_set(styles)[0]
    try:
        return emotions[name]
    except KeyError:
        raise FactsError(f"unknown emotion {name!r}; known: {', '.join(emotions)}") from None


def make_actors(n: int, seed: int = 0, styles: str = DEFAULT_STYLES) -> list[Actor]:
    """``n`` actors of style set ``styles``: the hand-written ones, then seeded random ones with distinct voices.

    The random actors' habits of the expressive set come from their own random stream, so the
    classic set's actors stay what they were.
    """
    if n < 1:
        raise FactsError(f"at least one actor is needed, got {n}")
    _, hand, habits = _style_set(styles)
    actors = list(hand[:n])
    rng = np.random.default_rng([seed, 11])
    habit_rng = np.random.default_rng([seed, 12])
    for k in range(len(actors), n):
        actor = Actor(
            name=f"actor{k + 1}",
            voice=_VOICES[(k - len(hand)) % len(_VOICES)],
            rate=int(rng.integers(150, 190)),
            pitch=int(rng.integers(35, 65)),
            articulation=float(rng.uniform(0.9, 1.12)),
            smile_asymmetry=float(rng.uniform(-0.3, 0.3)),
            brow_habit=float(rng.uniform(0.1, 0.7)),
            brow_base=float(rng.uniform(0.0, 0.1)),
            blinks_per_minute=float(rng.uniform(8, 28)),
            nod_habit=float(rng.uniform(0.1, 0.8)),
            head_energy=float(rng.uniform(0.7, 1.3)),
            mouth_side=float(rng.uniform(-0.05, 0.05)),
            head_roll=float(rng.uniform(-0.04, 0.04)),
        )
        drop, pull = float(habit_rng.uniform(0.0, 0.35)), float(habit_rng.uniform(-0.35, 0.35))
        actors.append(replace(actor, open_vowel_drop=drop, stress_pull=pull) if habits else actor)
    return actors
