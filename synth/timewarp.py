"""Time warps between a take's clock and its sentence's canonical clock, and their files.

Every take of a sentence speaks the same phones; only their timing differs (actor and
emotion change the speech rate). Each sentence is also spoken once in a canonical voice (the
reference timeline), and a take's :class:`Warp` maps its time to canonical time: piecewise
linear through the start and end of every phone (pauses map linearly between them), from 0 to
the end of the audio. Two takes of one pair group thus correspond frame to frame through
canonical time (:func:`corresponding_frames`), and the phone a frame falls in is the same
phone in both.

The warp file (``.npz``), schema ``facts.warp`` version 1, holds ``knots_take`` and
``knots_canonical`` (float64, the piecewise-linear map), ``canonical_times`` (float64, one
per animation frame: the warp sampled at ``frame / fps``), ``fps``, ``duration`` (take
seconds), ``canonical_duration`` and ``pair_group``. :func:`read_warp` refuses other schema
versions (:class:`SchemaVersionError`) and malformed contents (:class:`FormatError`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.versioned_npz import open_versioned_npz, write_versioned_npz

from .espeak import Phone

SCHEMA = "facts.warp"
VERSION = 1
KNOWN_VERSIONS = (1,)


@dataclass(frozen=True, eq=False)
class Warp:
    """A monotone piecewise-linear map from take time to canonical time."""

    knots_take: np.ndarray
    knots_canonical: np.ndarray
    fps: float
    duration: float
    canonical_duration: float
    pair_group: str

    @property
    def n_frames(self) -> int:
        """Animation frames of the take: enough to cover its audio."""
        return frame_count(self.duration, self.fps)

    def frame_times(self) -> np.ndarray:
        """Take time of each frame (seconds)."""
        return np.arange(self.n_frames) / self.fps

    def to_canonical(self, t: np.ndarray) -> np.ndarray:
        """Canonical times for take times ``t``."""
        return np.interp(t, self.knots_take, self.knots_canonical)

    def to_take(self, u: np.ndarray) -> np.ndarray:
        """Take times for canonical times ``u`` (the inverse map)."""
        return np.interp(u, self.knots_canonical, self.knots_take)

    def canonical_times(self) -> np.ndarray:
        """Canonical time of each animation frame."""
        return self.to_canonical(self.frame_times())


def frame_count(duration: float, fps: float) -> int:
    """Frames at ``fps`` that cover ``duration`` seconds (at least one)."""
    return max(1, int(np.ceil(duration * fps - 1e-9)))


def _knots(phones: Sequence[Phone], duration: float) -> np.ndarray:
    pts = [0.0]
    for p in phones:
        pts += [p.start_s, p.end_s]
    pts.append(duration)
    return np.array(pts, dtype=np.float64)


def build_warp(take: Sequence[Phone], take_duration: float, canonical: Sequence[Phone],
               canonical_duration: float, fps: float, pair_group: str) -> Warp:
    """The warp from ``take``'s phones onto ``canonical``'s (the same phones, other timing).

    Raises :class:`FactsError` if the phone sequences differ (naming the first difference).
    """
    if len(take) != len(canonical) or any(a.ipa != b.ipa for a, b in zip(take, canonical)):
        k = next((i for i, (a, b) in enumerate(zip(take, canonical)) if a.ipa != b.ipa), min(len(take), len(canonical)))
        ta = take[k].ipa if k < len(take) else "(end)"
        ca = canonical[k].ipa if k < len(canonical) else "(end)"
        raise FactsError(f"pair group {pair_group}: phone {k} is {ta!r} in this take but {ca!r} canonically; "
                         "the voices must share a phone set")
    x, y = _knots(take, take_duration), _knots(canonical, canonical_duration)
    # keep strictly increasing take knots (touching phones repeat a knot)
    keep = np.concatenate([[True], np.diff(x) > 1e-9])
    x, y = x[keep], np.maximum.accumulate(y[keep])
    return Warp(x, y, float(fps), float(take_duration), float(canonical_duration), pair_group)


def corresponding_frames(a: Warp, b: Warp) -> np.ndarray:
    """For each frame of take ``a``, the frame of take ``b`` at the same canonical time."""
    if a.pair_group != b.pair_group:
        raise FactsError(f"takes of different pair groups ({a.pair_group}, {b.pair_group}) do not correspond")
    t_b = b.to_take(a.canonical_times())
    return np.clip(np.rint(t_b * b.fps).astype(np.int64), 0, b.n_frames - 1)


def write_warp(path: str | os.PathLike[str], warp: Warp) -> Path:
    """Write ``warp`` atomically; return the path."""
    return write_versioned_npz(
        path,
        SCHEMA,
        VERSION,
        {
            "knots_take": warp.knots_take,
            "knots_canonical": warp.knots_canonical,
            "canonical_times": warp.canonical_times(),
            "fps": np.array(warp.fps),
            "duration": np.array(warp.duration),
            "canonical_duration": np.array(warp.canonical_duration),
            "pair_group": np.array(warp.pair_group),
        },
    )


def read_warp(path: str | os.PathLike[str]) -> Warp:
    """Read a warp file; refuse unknown versions and malformed contents."""
    with open_versioned_npz(path, SCHEMA, KNOWN_VERSIONS, "facts warp") as z:
        try:
            x = np.asarray(z["knots_take"], np.float64)
            y = np.asarray(z["knots_canonical"], np.float64)
            warp = Warp(x, y, float(z["fps"]), float(z["duration"]), float(z["canonical_duration"]),
                        str(z["pair_group"]))
        except KeyError as e:
            raise FormatError(path, f"missing array {e}") from None
    if x.shape != y.shape or x.ndim != 1 or len(x) < 2 or (np.diff(x) <= 0).any() or (np.diff(y) < 0).any():
        raise FormatError(path, "knots must be two equal-length rising sequences")
    if not (np.isfinite(warp.fps) and warp.fps > 0):
        raise FormatError(path, f"bad frame rate {warp.fps}")
    return warp
