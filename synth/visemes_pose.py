"""Articulatory targets of the 16 visemes, and how articulation drives ARKit shapes.

Speech is modelled in a small articulatory space, ``PARAMS``: jaw opening, lower-lip drop,
upper-lip raise, lip spread, rounding (pucker), funnelling, lower-lip tuck (labiodentals),
lip press (bilabials) and tongue show (dentals). ``TARGETS[v, p]`` is viseme ``v``'s target for
parameter ``p`` and ``DOMINANCE[v, p]`` how strongly it holds that target against its
neighbours in the Cohen-Massaro blend (:mod:`facts.synth.coarticulation`): vowels dominate
the jaw, bilabials the press, labiodentals the tuck, rounded sounds the rounding, and
consonants that do not care about a parameter (``t`` for rounding) take their neighbours'
values through low dominance (anticipatory rounding in "two").

Bilabial lip closure is not a target here: it is a constraint applied after blending and
after styles (:func:`facts.synth.coarticulation.apply_closure`), so no neighbour and no style
can hold the lips apart.

:func:`to_arkit` maps articulation ``[frames, P]`` to ARKit-52 weights, with a per-actor
articulation width and a left/right asymmetry. Raises nothing: inputs are internal arrays.
"""

from __future__ import annotations

import numpy as np

from facts.phonemes.visemes import N_VISEMES, VISEMES
from facts.toolkit.arkit import ARKIT_52

PARAMS: tuple[str, ...] = ("jaw", "lower_down", "upper_up", "spread", "round", "funnel", "tuck", "press", "tongue")
P = {name: i for i, name in enumerate(PARAMS)}

# viseme: (targets by PARAMS order), (dominances by PARAMS order)
_TABLE: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    #        jaw   ldown uup   spread round funnel tuck press tongue
    "sil": ((0.03, 0.00, 0.00, 0.00, 0.00, 0.00, 0.00, 0.00, 0.00), (0.50, 0.40, 0.40, 0.30, 0.30, 0.30, 0.40, 0.40, 0.50)),
    "p":   ((0.06, 0.00, 0.00, 0.05, 0.00, 0.00, 0.00, 0.60, 0.00), (0.60, 0.60, 0.60, 0.15, 0.10, 0.30, 0.60, 1.00, 0.50)),
    "t":   ((0.12, 0.12, 0.06, 0.15, 0.00, 0.00, 0.00, 0.00, 0.00), (0.50, 0.30, 0.30, 0.20, 0.10, 0.10, 0.40, 0.50, 0.50)),
    "S":   ((0.10, 0.22, 0.22, 0.00, 0.30, 0.50, 0.00, 0.00, 0.00), (0.50, 0.60, 0.60, 0.60, 0.80, 0.90, 0.40, 0.50, 0.50)),
    "T":   ((0.13, 0.15, 0.06, 0.10, 0.00, 0.00, 0.00, 0.00, 0.35), (0.50, 0.40, 0.30, 0.20, 0.10, 0.10, 0.40, 0.50, 1.00)),
    "f":   ((0.08, 0.00, 0.22, 0.05, 0.00, 0.00, 0.70, 0.00, 0.00), (0.60, 0.90, 0.80, 0.20, 0.30, 0.50, 1.00, 0.40, 0.50)),
    "k":   ((0.18, 0.10, 0.05, 0.10, 0.00, 0.00, 0.00, 0.00, 0.00), (0.30, 0.20, 0.20, 0.10, 0.10, 0.10, 0.40, 0.50, 0.50)),
    "i":   ((0.14, 0.15, 0.10, 0.55, 0.00, 0.00, 0.00, 0.00, 0.00), (0.80, 0.60, 0.60, 0.90, 0.60, 0.60, 0.40, 0.80, 0.50)),
    "r":   ((0.13, 0.10, 0.10, 0.00, 0.40, 0.30, 0.00, 0.00, 0.00), (0.40, 0.40, 0.40, 0.60, 0.80, 0.70, 0.40, 0.50, 0.50)),
    "s":   ((0.07, 0.12, 0.12, 0.35, 0.00, 0.00, 0.00, 0.00, 0.00), (0.80, 0.40, 0.40, 0.60, 0.20, 0.20, 0.40, 0.50, 0.50)),
    "u":   ((0.13, 0.05, 0.05, 0.00, 0.80, 0.35, 0.00, 0.00, 0.00), (0.70, 0.50, 0.50, 0.90, 1.00, 0.90, 0.40, 0.80, 0.50)),
    "@":   ((0.28, 0.18, 0.08, 0.10, 0.00, 0.00, 0.00, 0.00, 0.00), (0.80, 0.60, 0.50, 0.40, 0.40, 0.40, 0.40, 0.80, 0.50)),
    "a":   ((0.46, 0.35, 0.12, 0.12, 0.00, 0.00, 0.00, 0.00, 0.00), (1.00, 0.80, 0.60, 0.50, 0.60, 0.60, 0.40, 0.80, 0.50)),
    "e":   ((0.32, 0.25, 0.10, 0.35, 0.00, 0.00, 0.00, 0.00, 0.00), (0.90, 0.70, 0.50, 0.80, 0.60, 0.60, 0.40, 0.80, 0.50)),
    "E":   ((0.34, 0.28, 0.10, 0.18, 0.00, 0.00, 0.00, 0.00, 0.00), (0.90, 0.70, 0.50, 0.50, 0.60, 0.60, 0.40, 0.80, 0.50)),
    "O":   ((0.36, 0.15, 0.05, 0.00, 0.55, 0.50, 0.00, 0.00, 0.00), (0.90, 0.60, 0.50, 0.80, 0.90, 0.90, 0.40, 0.80, 0.50)),
}

TARGETS: np.ndarray = np.array([_TABLE[v][0] for v in VISEMES], dtype=np.float64)
DOMINANCE: np.ndarray = np.array([_TABLE[v][1] for v in VISEMES], dtype=np.float64)
assert TARGETS.shape == DOMINANCE.shape == (N_VISEMES, len(PARAMS))

#: Visemes whose vowels open the mouth widely (the ones checked for an open lip gap).
OPEN_VISEMES: tuple[int, ...] = (VISEMES.index("a"),)
#: Open and half-open vowels (where an actor's open-vowel habits show).
OPEN_VOWEL_VISEMES: tuple[int, ...] = tuple(VISEMES.index(v) for v in ("a", "E", "e", "@", "O"))

_A = {name: i for i, name in enumerate(ARKIT_52)}


def arkit_index(name: str) -> int:
    """Column of ARKit shape ``name`` in :data:`~facts.toolkit.arkit.ARKIT_52` order."""
    return _A[name]


def to_arkit(art: np.ndarray, width: float = 1.0, jaw_scale: float = 1.0, asymmetry: float = 0.0) -> np.ndarray:
    """ARKit-52 weights ``[frames, 52]`` from articulation ``[frames, len(PARAMS)]``.

    ``width`` scales the lip shapes and ``jaw_scale`` the jaw (an actor's wide or narrow
    articulation, an emotion's energy); ``asymmetry`` > 0 makes the left side of paired
    shapes stronger. ``mouthClose`` is left at 0 for :func:`~facts.synth.coarticulation.apply_closure`.
    """
    f = art.shape[0]
    w = np.zeros((f, len(ARKIT_52)), dtype=np.float64)
    left, right = 1.0 + asymmetry, 1.0 - asymmetry
    lips = art * width

    def pair(stem: str, value: np.ndarray) -> None:
        w[:, _A[stem + "Left"]] = value * left
        w[:, _A[stem + "Right"]] = value * right

    w[:, _A["jawOpen"]] = art[:, P["jaw"]] * jaw_scale
    pair("mouthLowerDown", lips[:, P["lower_down"]])
    pair("mouthUpperUp", lips[:, P["upper_up"]] + 0.25 * lips[:, P["tuck"]])
    pair("mouthStretch", 0.5 * lips[:, P["spread"]])
    w[:, _A["mouthPucker"]] = lips[:, P["round"]]
    w[:, _A["mouthFunnel"]] = lips[:, P["funnel"]]
    w[:, _A["mouthRollLower"]] = 0.7 * art[:, P["tuck"]]
    pair("mouthPress", 0.6 * art[:, P["press"]])
    w[:, _A["tongueOut"]] = 0.3 * art[:, P["tongue"]]
    return np.clip(w, 0.0, 1.0)
