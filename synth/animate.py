"""One take's animation: speech articulation, style and non-speech motion on one timeline.

:func:`render_take` builds ARKit-52 weights plus the nine Live Link Face rotation columns at
``FPS`` (60 Hz) for a take whose phones, warp and motion plan are known:

1. visemes of the take's token spans are blended by coarticulation
   (:func:`facts.synth.coarticulation.articulate`, crispness, lag and smoothing from the
   emotion) and mapped to ARKit shapes with the actor's articulation width and the emotion's
   jaw and lip energy;
2. the actor's phone-class habits are added: a lower-lip drop on open vowels, a corner pull
   on stressed vowels (both scaled by the emotion's lip energy);
3. the emotion's static expression is added (a smile scaled by the actor's asymmetry and
   giving way to lip rounding and, in the expressive styles, to bilabial closures), with a
   slow swell;
4. blinks, gaze, brow emphasis and head motion come from :mod:`facts.synth.motion`;
5. last, the bilabial closure constraint closes the lips over every ``p b m`` whatever was
   added before (:func:`facts.synth.coarticulation.apply_closure`).

``CONTROL_NAMES`` is the column order: ``ARKIT_52`` then ``ROTATIONS``. Raises nothing.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from facts.toolkit.arkit import ARKIT_52

from .coarticulation import apply_closure, articulate, closure_envelope, interval_envelope, smooth
from .espeak import Phone
from .motion import ROTATIONS, MotionPlan, render_motion
from .phonemap import PhoneMapper, TokenSpan
from .styles import Actor, Emotion
from .timewarp import Warp
from .visemes_pose import OPEN_VOWEL_VISEMES, P, arkit_index, to_arkit

FPS = 60.0
CONTROL_NAMES: tuple[str, ...] = ARKIT_52 + ROTATIONS
BASE_THETA = 30.0  # dominance fall-off per second at neutral crispness
_SMILES = ("mouthSmileLeft", "mouthSmileRight")
SMILE_CLOSURE_RELEASE_S = 0.08  # how far either side of a p b m the smile eases off


def style_offsets(actor: Actor, emotion: Emotion) -> np.ndarray:
    """The static ARKit offsets ``[52]`` of an emotion as this actor shows it."""
    off = np.zeros(len(ARKIT_52))
    for name, value in emotion.offsets:
        if name in _SMILES:
            value *= 1.0 + actor.smile_asymmetry if name.endswith("Left") else 1.0 - actor.smile_asymmetry
        off[arkit_index(name)] += value
    if actor.mouth_side > 0:
        off[arkit_index("mouthRight")] += actor.mouth_side
    elif actor.mouth_side < 0:
        off[arkit_index("mouthLeft")] -= actor.mouth_side
    return off


def viseme_spans(spans: Sequence[TokenSpan], mapper: PhoneMapper) -> list[tuple[float, float, int]]:
    """(start, end, viseme index) for each token span."""
    return [(s.start_s, s.end_s, mapper.viseme(s.token)) for s in spans]


def phone_class_habits(
    vspans: Sequence[tuple[float, float, int]],
    phones: Sequence[Phone],
    times: np.ndarray,
    actor: Actor,
    emotion: Emotion,
) -> np.ndarray:
    """ARKit additions ``[frames, 52]`` of an actor's phone-class habits (zero for classic actors)."""
    add = np.zeros((len(times), len(ARKIT_52)))
    if actor.open_vowel_drop:
        env = interval_envelope([(a, b) for a, b, v in vspans if v in OPEN_VOWEL_VISEMES], times)
        for name in ("mouthLowerDownLeft", "mouthLowerDownRight"):
            add[:, arkit_index(name)] += actor.open_vowel_drop * emotion.lips * env
    if actor.stress_pull:
        env = interval_envelope([(p.start_s, p.end_s) for p in phones if p.stress == 1], times, ramp_s=0.06)
        side = "Left" if actor.stress_pull > 0 else "Right"
        pull = abs(actor.stress_pull) * emotion.lips * env
        add[:, arkit_index("mouthSmile" + side)] += 0.6 * pull
        add[:, arkit_index("mouthDimple" + side)] += pull
        add[:, arkit_index("mouthStretch" + side)] += 0.4 * pull
    return add


def render_take(
    spans: Sequence[TokenSpan],
    phones: Sequence[Phone],
    n_words: int,
    mapper: PhoneMapper,
    warp: Warp,
    plan: MotionPlan,
    actor: Actor,
    emotion: Emotion,
) -> np.ndarray:
    """Values ``[frames, len(CONTROL_NAMES)]`` (float32) of one take."""
    times = warp.frame_times()
    canon = warp.canonical_times()
    vspans = viseme_spans(spans, mapper)
    # a lagging articulation reaches each phone late: it shows at t what the phones ask at t - lag
    art = articulate(vspans, times - emotion.lag_s, warp.duration, theta=BASE_THETA * emotion.crispness)
    if emotion.smoothing_s > 0:
        art = smooth(art, emotion.smoothing_s * FPS)
    w = to_arkit(
        art,
        width=actor.articulation * emotion.lips,
        jaw_scale=actor.articulation * emotion.jaw,
        asymmetry=0.3 * actor.smile_asymmetry,
    )
    w += phone_class_habits(vspans, phones, times - emotion.lag_s, actor, emotion)
    swell = 1.0 + 0.08 * np.sin(2 * np.pi * 0.13 * canon + plan.head_phase[0, 0])
    offsets = style_offsets(actor, emotion)[None, :] * swell[:, None]
    rounding = np.clip(art[:, P["round"]] / 0.8, 0.0, 1.0)
    smile = 1.0 - emotion.smile_yield * rounding
    if emotion.smile_closure_yield:
        smile *= 1.0 - emotion.smile_closure_yield * closure_envelope(vspans, times, FPS, SMILE_CLOSURE_RELEASE_S)
    for name in _SMILES:
        offsets[:, arkit_index(name)] *= smile
    add, rot = render_motion(plan, actor, emotion, times, canon, warp.to_take, phones, n_words)
    w = np.clip(w + offsets + add, 0.0, 1.0)
    w = apply_closure(w, closure_envelope(vspans, times, FPS))
    return np.concatenate([np.clip(w, 0.0, 1.0), rot], axis=1).astype(np.float32)
