"""Cohen-Massaro coarticulation, and the bilabial closure constraint.

:func:`articulate` blends viseme targets over time. Every segment ``s`` (a phone's viseme, or
``sil`` for a pause) has, per articulatory parameter ``p``, a target ``T[s, p]`` and a
dominance that peaks at the segment and falls off exponentially outside it::

    D_s,p(t) = alpha[s, p] * exp(-theta * d_s(t)),   d_s(t) = max(0, |t - centre_s| - plateau_s)

with ``plateau_s`` half of the segment's half-length (so a segment holds its target through
its middle half). The parameter track is the dominance-weighted mean of the targets,
``x_p(t) = sum_s D_s,p(t) T[s, p] / sum_s D_s,p(t)``. ``theta`` (per second) sets how crisp
the articulation is: larger means less coarticulation (an emotion's articulation speed).

Blending alone cannot guarantee that lips close for ``p b m`` next to an open vowel, so
:func:`closure_envelope` and :func:`apply_closure` add a constraint after blending and after
styles: the envelope is 1 over each bilabial (widened by half a frame, so the frame nearest
any bilabial's centre is fully closed) and ramps to 0 over ``release_s`` either side; under
it ``mouthClose`` follows ``jawOpen`` (ARKit's mouthClose exactly cancels the jaw's lip
opening), shapes that part or roll the lips fade out, the lips press and the cheeks fill
slightly.

Two helpers serve the expressive styles (:mod:`facts.synth.styles`): :func:`interval_envelope`
(a smooth 0..1 envelope over chosen intervals, such as the open vowels or the stressed ones)
and :func:`smooth` (zero-phase smoothing of a track, for sad speech's sluggish transitions).

Raises nothing: inputs come from the synthesiser.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from facts.phonemes.visemes import BILABIAL, SIL

from .visemes_pose import DOMINANCE, TARGETS, arkit_index

#: Shapes that part, roll or shift the lips; they fade out while the lips are closed.
LIP_OPENERS: tuple[str, ...] = (
    "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft", "mouthUpperUpRight",
    "mouthFunnel", "mouthRollLower", "mouthRollUpper", "mouthShrugUpper", "mouthShrugLower",
    "jawForward", "jawLeft", "jawRight", "tongueOut",
)
CLOSED_PRESS = 0.25
CLOSED_PUFF = 0.06


def segments(spans: Sequence[tuple[float, float, int]], duration: float) -> np.ndarray:
    """``[S, 3]`` (start, end, viseme) with ``sil`` segments filling the pauses and the edges."""
    out: list[tuple[float, float, int]] = []
    t = 0.0
    for start, end, vis in spans:
        if start > t + 1e-6:
            out.append((t, start, SIL))
        out.append((start, end, vis))
        t = max(t, end)
    if duration > t + 1e-6:
        out.append((t, duration, SIL))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def articulate(
    spans: Sequence[tuple[float, float, int]],
    times: np.ndarray,
    duration: float,
    theta: float = 30.0,
) -> np.ndarray:
    """Articulation ``[frames, P]`` at ``times`` from (start, end, viseme) spans."""
    seg = segments(spans, duration)
    vis = seg[:, 2].astype(np.int64)
    centre = (seg[:, 0] + seg[:, 1]) / 2
    plateau = (seg[:, 1] - seg[:, 0]) / 4
    dist = np.maximum(np.abs(times[None, :] - centre[:, None]) - plateau[:, None], 0.0)  # [S, F]
    fall = np.exp(-theta * dist)
    dom = DOMINANCE[vis][:, None, :] * fall[:, :, None]  # [S, F, P]
    num = (dom * TARGETS[vis][:, None, :]).sum(axis=0)
    return num / np.maximum(dom.sum(axis=0), 1e-12)


def closure_envelope(
    spans: Sequence[tuple[float, float, int]], times: np.ndarray, fps: float, release_s: float = 0.03
) -> np.ndarray:
    """Closure strength ``[frames]`` in [0, 1]: 1 over each bilabial, ramping off over ``release_s``."""
    env = np.zeros(len(times))
    half = 0.5 / fps
    for start, end, vis in spans:
        if vis != BILABIAL:
            continue
        a, b = start - half, end + half
        d = np.maximum(np.maximum(a - times, times - b), 0.0)
        env = np.maximum(env, np.clip(1.0 - d / release_s, 0.0, 1.0))
    return env


def apply_closure(weights: np.ndarray, envelope: np.ndarray) -> np.ndarray:
    """ARKit-52 ``weights`` with the lips closed where ``envelope`` is 1 (a new array)."""
    w = weights.copy()
    keep = 1.0 - envelope
    for name in LIP_OPENERS:
        w[:, arkit_index(name)] *= keep
    jaw = w[:, arkit_index("jawOpen")]
    close = arkit_index("mouthClose")
    w[:, close] = np.minimum(np.maximum(w[:, close] * keep, envelope * jaw), jaw)
    for name in ("mouthPressLeft", "mouthPressRight"):
        col = arkit_index(name)
        w[:, col] = np.maximum(w[:, col], CLOSED_PRESS * envelope)
    # air pressure behind closed lips
    puff = arkit_index("cheekPuff")
    w[:, puff] = np.maximum(w[:, puff], CLOSED_PUFF * envelope)
    return w


def interval_envelope(intervals: Sequence[tuple[float, float]], times: np.ndarray, ramp_s: float = 0.04) -> np.ndarray:
    """``[frames]`` in [0, 1]: 1 inside each ``(start, end)`` interval, easing to 0 over ``ramp_s`` outside."""
    env = np.zeros(len(times))
    for start, end in intervals:
        d = np.maximum(np.maximum(start - times, times - end), 0.0) / ramp_s
        x = np.clip(1.0 - d, 0.0, 1.0)
        env = np.maximum(env, x * x * (3 - 2 * x))
    return env


def smooth(x: np.ndarray, frames: float) -> np.ndarray:
    """``x [T, ...]`` low-passed along time by a one-pole filter run forward then backward (no lag).

    ``frames`` is the filter's time constant in frames; 0 returns a copy.
    """
    y = np.array(x, np.float64)
    if frames <= 0 or len(y) < 2:
        return y
    a = 1.0 - np.exp(-1.0 / frames)
    for t in range(1, len(y)):
        y[t] = y[t - 1] + a * (y[t] - y[t - 1])
    for t in range(len(y) - 2, -1, -1):
        y[t] = y[t + 1] + a * (y[t] - y[t + 1])
    return y
