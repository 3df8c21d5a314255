"""Timed phones from any source (a TextGrid, a forced aligner) turned into an aligned take.

Offers :class:`PhoneInterval` and :func:`aligned_from_intervals`, which samples intervals at
the animation's frame times and builds the same :class:`~facts.phonemes.aligned.AlignedTake`
the neural recogniser produces, so later stages cannot tell the sources apart.

Sampling convention: the frame at time ``t`` belongs to the interval with
``start <= t < end`` (half-open, so a frame exactly on a boundary belongs to the later
phone); a frame time within :data:`BOUNDARY_EPS` of a boundary counts as on it, so frame
times computed as ``i / fps`` agree with boundaries written as decimals. Times outside
every interval, and intervals whose token is ``None``, are silence.

What a frame holds: ``phoneme_logprobs`` is 0 (probability 1) on the frame's token and
:data:`~facts.phonemes.aligned.LOG_FLOOR` elsewhere; silence puts that unit mass on the
inventory's CTC blank (``inventory.blank``: ``<pad>``, index 0, in the default inventory),
the token the recogniser itself emits where no phone is. ``viseme_probs`` is one-hot on the
token's viseme from :func:`facts.phonemes.viseme_map.token_visemes`, and on ``sil`` for
silence.

:func:`token_lookup` gives the token -> index map the phone sources use to find tokens.

Raises :class:`~facts.toolkit.errors.FactsError` for overlapping intervals, a token outside
the inventory, an interval that ends before it starts, or an empty or non-finite frame-time
array.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from facts.toolkit.errors import FactsError

from .aligned import LOG_FLOOR, AlignedTake
from .inventory import Inventory
from .viseme_map import token_visemes
from .visemes import N_VISEMES, SIL

#: Frame times this close to an interval boundary are treated as exactly on it (seconds).
BOUNDARY_EPS = 1e-9


@dataclass(frozen=True)
class PhoneInterval:
    """One timed phone: ``token`` is an inventory index, or ``None`` for silence.

    ``label`` is the source's own spelling (``AH0``, ``sp``, ``ɑː``), kept for messages.
    """

    start: float
    end: float
    token: int | None
    label: str

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start) and math.isfinite(self.end)):
            raise FactsError(f"phone {self.label!r} has a non-finite time ({self.start}..{self.end})")
        if self.end < self.start:
            raise FactsError(f"phone {self.label!r} ends at {self.end:.3f} s, before it starts at {self.start:.3f} s")


def token_lookup(inventory: Inventory) -> dict[str, int]:
    """Token (exact code points) -> index for ``inventory``."""
    return {tok: i for i, tok in enumerate(inventory.tokens)}


def _checked(intervals: Iterable[PhoneInterval], n_tokens: int) -> list[PhoneInterval]:
    ordered = sorted(intervals, key=lambda iv: (iv.start, iv.end))
    for prev, cur in zip(ordered, ordered[1:]):
        if cur.start < prev.end - BOUNDARY_EPS:
            raise FactsError(
                f"phones overlap: {prev.label!r} {prev.start:.3f}..{prev.end:.3f} s and "
                f"{cur.label!r} {cur.start:.3f}..{cur.end:.3f} s"
            )
    for iv in ordered:
        if iv.token is not None and not 0 <= iv.token < n_tokens:
            raise FactsError(f"phone {iv.label!r} at {iv.start:.3f} s has token {iv.token}, "
                             f"outside the {n_tokens}-token inventory")
    return ordered


def frame_tokens(intervals: Sequence[PhoneInterval], frame_times: np.ndarray) -> np.ndarray:
    """The token index of each frame time (``-1`` for silence), by the module's convention.

    ``intervals`` must be sorted and non-overlapping (as :func:`aligned_from_intervals`
    ensures).
    """
    t = np.asarray(frame_times, dtype=np.float64)
    out = np.full(t.shape, -1, dtype=np.int64)
    if not intervals:
        return out
    starts = np.array([iv.start for iv in intervals])
    ends = np.array([iv.end for iv in intervals])
    tokens = np.array([-1 if iv.token is None else iv.token for iv in intervals], dtype=np.int64)
    # The last interval starting at or before t (with the boundary tolerance) is the only
    # candidate; t belongs to it if t is before its end.
    k = np.searchsorted(starts, t + BOUNDARY_EPS, side="right") - 1
    inside = (k >= 0) & (t < ends[np.clip(k, 0, None)] - BOUNDARY_EPS)
    out[inside] = tokens[k[inside]]
    return out


def aligned_from_intervals(
    intervals: Iterable[PhoneInterval],
    frame_times: np.ndarray,
    fps: float,
    inventory: Inventory,
    phone_source: str,
    provenance: dict[str, Any],
) -> AlignedTake:
    """An aligned take holding, at each frame time, the phone whose interval contains it.

    ``frame_times`` are the animation's frame times in seconds (usually ``i / fps``);
    ``inventory`` is the token inventory (:func:`facts.phonemes.inventory.load_inventory`);
    ``phone_source`` and ``provenance`` are stored in the take as given.
    """
    times = np.asarray(frame_times, dtype=np.float64)
    if times.ndim != 1 or times.size == 0:
        raise FactsError(f"frame times must be a non-empty 1-D array, got shape {times.shape}")
    if not np.isfinite(times).all():
        raise FactsError(f"frame time {int(np.argmin(np.isfinite(times)))} is not finite")
    if not (math.isfinite(fps) and fps > 0):
        raise FactsError(f"fps must be a positive number, got {fps}")
    tokens = inventory.tokens
    ordered = _checked(intervals, len(tokens))
    per_frame = frame_tokens(ordered, times)
    silent = per_frame < 0
    token_ids = np.where(silent, inventory.blank, per_frame)
    frames = np.arange(times.size)

    logprobs = np.full((times.size, len(tokens)), LOG_FLOOR, dtype=np.float32)
    logprobs[frames, token_ids] = 0.0
    viseme_of = np.asarray(token_visemes(tokens), dtype=np.int64)
    viseme_ids = np.where(silent, SIL, viseme_of[token_ids])
    visemes = np.zeros((times.size, N_VISEMES), dtype=np.float32)
    visemes[frames, viseme_ids] = 1.0
    return AlignedTake(
        phoneme_logprobs=logprobs,
        viseme_probs=visemes,
        frame_times=times,
        fps=float(fps),
        tokens=tokens,
        phone_source=phone_source,
        provenance=dict(provenance),
    )
