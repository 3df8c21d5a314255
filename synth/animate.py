"""One take's animation: speech articulation, style and non-speech motion on one timeline.

:func:`render_take` builds ARKit-52 weights plus the nine Live Link Face rotation columns at
``FPS`` (60 Hz) for a take whose phones, warp and motion plan are known:

1. visemes of the take's token spans are blended by coarticulation
   (:func:`facts.synth.coarticulation.articulate`, crispness from the emotion) and mapped to
   ARKit shapes with the actor's articulation width and the emotion's jaw and lip energy;
2. the emotion's static expression is added (a smile scaled by the actor's asymmetry and
   giving way to lip rounding, so rounded vowels still pucker), with a slow swell;
3. blinks, gaze, brow emphasis and head motion come from :mod:`facts.synth.motion`;
4. last, the bilabial closure constraint closes the lips over every ``p b m`` whatever was
   added before (:func:`facts.synth.coarticulation.apply_closure`).

``CONTROL_NAMES`` is the column order: ``ARKIT_52`` then ``ROTATIONS``. Raises nothing.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from facts.toolkit.arkit import ARKIT_52

from .coarticulation import apply_closure, articulate, closure_envelope
from .espeak import Phone
from .motion import ROTATIONS, MotionPlan, render_motion
from .phonemap import PhoneMapper, TokenSpan
from .styles import Actor, Emotion
from .timewarp import Warp
from .visemes_pose import P, arkit_index, to_arkit

FPS = 60.0
CONTROL_NAMES: tuple[str, ...] = ARKIT_52 + ROTATIONS
BASE_THETA = 30.0  # dominance fall-off per second at neutral crispness
_SMILES = ("mouthSmileLeft", "mouthSmileRight")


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
    art = articulate(vspans, times, warp.duration, theta=BASE_THETA * emotion.crispness)
    w = to_arkit(
        art,
        width=actor.articulation * emotion.lips,
        jaw_scale=actor.articulation * emotion.jaw,
        asymmetry=0.3 * actor.smile_asymmetry,
    )
    swell = 1.0 + 0.08 * np.sin(2 * np.pi * 0.13 * canon + plan.head_phase[0, 0])
    offsets = style_offsets(actor, emotion)[None, :] * swell[:, None]
    rounding = np.clip(art[:, P["round"]] / 0.8, 0.0, 1.0)
    for name in _SMILES:
        offsets[:, arkit_index(name)] *= 1.0 - 0.7 * rounding
    add, rot = render_motion(plan, actor, emotion, times, canon, warp.to_take, phones, n_words)
    w = np.clip(w + offsets + add, 0.0, 1.0)
    w = apply_closure(w, closure_envelope(vspans, times, FPS))
    return np.concatenate([np.clip(w, 0.0, 1.0), rot], axis=1).astype(np.float32)
