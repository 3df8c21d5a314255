"""Non-speech facial motion: blinks, eye saccades, brow emphasis and head motion.

Motion is planned once per (sentence, actor) in canonical time (:func:`plan_motion`) and then
rendered for each emotion on that take's own timeline (:func:`render_motion`), so takes of one
actor in different emotions blink, look around and nod at corresponding moments, which keeps
their frames paired. Emotions change amplitudes and rates on top of the shared plan: every
planned blink carries a uniform draw and an emotion keeps those under its rate, so a slower
blinker's blinks are a subset of a faster one's.

- Blinks: a Poisson process at the actor's rate (at least 0.6 s apart); each lasts about a
  quarter second (fast close, short hold, slower open) in real time, times the emotion's
  blink length, and comes the emotion's blink lag after the planned moment.
- Saccades: the gaze jumps every 0.2-2.5 s to a new small target (a few degrees) over 40 ms;
  it drives the ``eyeLook*`` shapes and the eye rotation columns (radians).
- Brows: on a share of the primary-stressed words (the actor's brow habit times the
  emotion's brow words) the brows rise (or, for an emotion with negative emphasis such as
  anger, lower) at the stressed vowel, led or lagged and decaying as the emotion says.
- Head: yaw, pitch and roll in radians as a sum of slow sinusoids in canonical time (a few
  degrees), scaled by actor and emotion energy, with the emotion's and actor's posture, plus
  nods on stressed words for actors with a nodding habit; the mouth drifts slightly toward
  the side the head turns to. Raised brows widen the eyes a little.

Raises nothing: inputs come from the synthesiser.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .espeak import Phone
from .styles import Actor, Emotion
from .visemes_pose import arkit_index

ROTATIONS: tuple[str, ...] = (
    "HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
    "RightEyeYaw", "RightEyePitch", "RightEyeRoll",
)
_MAX_BLINK_FACTOR = 1.3  # the highest emotion blink multiplier a plan allows for
_EYE_RANGE = 0.6  # radians of gaze that drive an eyeLook shape fully


@dataclass(frozen=True)
class MotionPlan:
    """Random choices shared by an actor's takes of one sentence (times are canonical)."""

    blink_times: np.ndarray
    blink_draws: np.ndarray
    saccade_times: np.ndarray
    gaze: np.ndarray  # [len(saccade_times) + 1, 2] yaw, pitch
    head_freq: np.ndarray  # [3, K] Hz
    head_phase: np.ndarray  # [3, K]
    head_amp: np.ndarray  # [3, K] radians
    word_draws: np.ndarray  # [words, 2]: brow draw, nod draw


def plan_motion(duration: float, n_words: int, actor: Actor, rng: np.random.Generator) -> MotionPlan:
    """Draw the shared motion plan for a canonical duration and word count."""
    rate = actor.blinks_per_minute * _MAX_BLINK_FACTOR / 60.0
    blinks = []
    t = float(rng.uniform(0.1, 1.0))
    while t < duration:
        blinks.append(t)
        t += max(0.6, float(rng.exponential(1.0 / rate)))
    saccades = []
    t = float(rng.uniform(0.2, 1.0))
    while t < duration:
        saccades.append(t)
        t += float(np.clip(rng.gamma(2.0, 0.45), 0.2, 2.5))
    gaze = np.column_stack([rng.normal(0, 0.07, len(saccades) + 1), rng.normal(0, 0.04, len(saccades) + 1)])
    k = 3
    return MotionPlan(
        blink_times=np.array(blinks),
        blink_draws=rng.uniform(0, 1, len(blinks)),
        saccade_times=np.array(saccades),
        gaze=np.clip(gaze, -0.25, 0.25),
        head_freq=rng.uniform(0.12, 0.7, (3, k)),
        head_phase=rng.uniform(0, 2 * np.pi, (3, k)),
        head_amp=rng.uniform(0.3, 1.0, (3, k)) * np.array([[0.045], [0.03], [0.015]]),
        word_draws=rng.uniform(0, 1, (n_words, 2)),
    )


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def blink_curve(times: np.ndarray, centres: Sequence[float], length: float = 1.0) -> np.ndarray:
    """Eyelid closure ``[frames]`` for blinks starting to close at ``centres`` (seconds).

    ``length`` stretches each blink in time (1: about a quarter second).
    """
    out = np.zeros(len(times))
    for c in centres:
        d = (times - c) / length
        close = _smoothstep(d / 0.07)
        open_ = 1.0 - _smoothstep((d - 0.10) / 0.15)
        out = np.maximum(out, np.where(d < 0.10, close, open_))
    return out


def _bump(times: np.ndarray, onset: float, rise: float, decay: float) -> np.ndarray:
    d = times - onset
    up = _smoothstep(d / rise)
    down = np.exp(-np.maximum(d - rise, 0.0) / decay)
    return np.where(d < 0, 0.0, up * down)


def stressed_onsets(phones: Sequence[Phone], n_words: int) -> np.ndarray:
    """Start time of each word's first primary-stressed phone (NaN for unstressed words)."""
    out = np.full(n_words, np.nan)
    for p in phones:
        if p.stress == 1 and 0 <= p.word < n_words and np.isnan(out[p.word]):
            out[p.word] = p.start_s
    return out


def render_motion(
    plan: MotionPlan,
    actor: Actor,
    emotion: Emotion,
    times: np.ndarray,
    canonical_times: np.ndarray,
    to_take_time: Callable[[np.ndarray], np.ndarray],
    phones: Sequence[Phone],
    n_words: int,
) -> tuple[np.ndarray, np.ndarray]:
    """``(arkit_add [frames, 52], rotations [frames, 9])`` for one take.

    ``times`` are the take's frame times, ``canonical_times`` their canonical times (the
    warp) and ``to_take_time`` maps canonical times back onto the take's clock.
    """
    f = len(times)
    add = np.zeros((f, 52))
    rot = np.zeros((f, len(ROTATIONS)))

    keep = plan.blink_draws < emotion.blink_rate / _MAX_BLINK_FACTOR
    moments = to_take_time(plan.blink_times[keep]) + emotion.blink_lag_s if keep.any() else []
    blinks = blink_curve(times, moments, emotion.blink_length)
    for name in ("eyeBlinkLeft", "eyeBlinkRight"):
        add[:, arkit_index(name)] += blinks

    gaze = np.tile(plan.gaze[0], (f, 1))
    for t, target, prev in zip(to_take_time(plan.saccade_times), plan.gaze[1:], plan.gaze[:-1]):
        gaze += _smoothstep((times - t) / 0.04)[:, None] * (target - prev)
    yaw, pitch = gaze[:, 0], gaze[:, 1]
    left, right = np.maximum(yaw, 0) / _EYE_RANGE, np.maximum(-yaw, 0) / _EYE_RANGE
    add[:, arkit_index("eyeLookOutLeft")] += left
    add[:, arkit_index("eyeLookInRight")] += left
    add[:, arkit_index("eyeLookInLeft")] += right
    add[:, arkit_index("eyeLookOutRight")] += right
    for side in ("Left", "Right"):
        add[:, arkit_index("eyeLookUp" + side)] += np.maximum(pitch, 0) / _EYE_RANGE
        add[:, arkit_index("eyeLookDown" + side)] += np.maximum(-pitch, 0) / _EYE_RANGE
    rot[:, 3], rot[:, 4] = yaw, pitch
    rot[:, 6], rot[:, 7] = yaw, pitch

    onsets = stressed_onsets(phones, n_words)
    brow = np.zeros(f)
    nod = np.zeros(f)
    for w in range(min(n_words, len(plan.word_draws))):
        if np.isnan(onsets[w]):
            continue
        brow_draw, nod_draw = plan.word_draws[w]
        if brow_draw < actor.brow_habit * emotion.brow_words:
            brow += _bump(times, onsets[w] - 0.05 - emotion.brow_lead_s, 0.08, 0.3 * emotion.brow_decay)
        if nod_draw < actor.nod_habit * 0.5:
            nod += _bump(times, onsets[w] - 0.08, 0.12, 0.18)
    brow = np.minimum(brow, 1.5) * 0.25 * abs(emotion.brow_emphasis)
    if emotion.brow_emphasis >= 0:
        add[:, arkit_index("browInnerUp")] += brow + actor.brow_base
        add[:, arkit_index("browOuterUpLeft")] += 0.8 * brow + actor.brow_base
        add[:, arkit_index("browOuterUpRight")] += 0.8 * brow + actor.brow_base
        add[:, arkit_index("eyeWideLeft")] += 0.4 * brow
        add[:, arkit_index("eyeWideRight")] += 0.4 * brow
    else:
        add[:, arkit_index("browDownLeft")] += brow
        add[:, arkit_index("browDownRight")] += brow
        add[:, arkit_index("browInnerUp")] += actor.brow_base

    energy = actor.head_energy * emotion.head_energy
    u = canonical_times[None, None, :]
    sway = (plan.head_amp[..., None] * np.sin(2 * np.pi * plan.head_freq[..., None] * u + plan.head_phase[..., None])).sum(axis=1)
    rot[:, 0] = energy * sway[0]
    rot[:, 1] = energy * sway[1] + emotion.head_pitch + 0.06 * energy * nod
    rot[:, 2] = energy * sway[2] + actor.head_roll
    # the mouth drifts a little toward the side the head turns to
    drift = 0.5 * rot[:, 0]
    add[:, arkit_index("mouthLeft")] += np.maximum(drift, 0)
    add[:, arkit_index("mouthRight")] += np.maximum(-drift, 0)
    return add, rot
