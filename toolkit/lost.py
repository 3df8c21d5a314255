"""Lost frames: rows where the capture lost the face, and how values are filled in for them.

Live Link Face writes a row of only the timecode and ``0`` for every frame where the phone
lost track of the face; a generic CSV may have rows that are empty apart from the time. The
readers mark such rows in a boolean mask (:data:`LOST_KEY` in ``Clip.extras``, present only
when at least one frame is lost) and fill their values by a policy (:data:`POLICIES`):

- ``interpolate`` (the default): linear across each gap from the tracked frames on either
  side; a gap at the start or end holds the nearest tracked frame;
- ``hold``: every lost frame repeats the last tracked frame before it (the first tracked
  frame for a gap at the start);
- ``error``: refuse the file, naming the first lost line.

The policy used is recorded as :data:`POLICY_KEY`. Writers of Live Link Face and CSV write
lost frames back as lost rows; :mod:`facts.datasets.build` leaves them out of training.

Offers :func:`lost_spans`, :func:`count_spans`, :func:`describe_spans`, :func:`fill_lost`, :func:`lost_mask` and
:func:`check_policy`. Raises :class:`~facts.toolkit.errors.FormatError` (``error`` policy,
or every frame lost) and :class:`~facts.toolkit.errors.FactsError` (unknown policy).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from .errors import FactsError, FormatError

LOST_KEY = "lost_frames"
POLICY_KEY = "lost_policy"
POLICIES = ("interpolate", "hold", "error")
DEFAULT_POLICY = "interpolate"


def check_policy(policy: str) -> str:
    """``policy`` if it is one of :data:`POLICIES`, else a :class:`FactsError`."""
    if policy not in POLICIES:
        raise FactsError(f"unknown lost-frame policy {policy!r} (known: {', '.join(POLICIES)})")
    return policy


def lost_spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` half-open frame ranges of the ``True`` runs of ``mask``."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def count_spans(mask: np.ndarray) -> str:
    """``"277 lost frames in 2 spans"``."""
    n = len(lost_spans(mask))
    return f"{int(np.count_nonzero(mask))} lost frames in {n} span{'s' if n != 1 else ''}"


def describe_spans(mask: np.ndarray, fps: float, limit: int = 6) -> str:
    """``"277 lost frames in 2 spans: frames 384-623 (4.00 s), ..."`` (0-based, last frame inclusive)."""
    spans = lost_spans(mask)
    shown = ", ".join(f"{a}-{b - 1} ({(b - a) / fps:.2f} s)" for a, b in spans[:limit])
    more = f" ... ({len(spans)} spans in all)" if len(spans) > limit else ""
    return f"{count_spans(mask)}: frames {shown}{more}"


def lost_mask(extras: dict[str, Any], n_frames: int) -> np.ndarray:
    """bool ``[n_frames]``: the clip's lost frames (all ``False`` when it has none)."""
    mask = extras.get(LOST_KEY)
    if mask is None or len(mask) != n_frames:
        return np.zeros(n_frames, bool)
    return np.asarray(mask, bool)


def fill_lost(
    values: np.ndarray,
    mask: np.ndarray,
    policy: str,
    path: str | os.PathLike[str] | None = None,
    line_numbers: Sequence[int] | None = None,
) -> np.ndarray:
    """``values`` (float64 ``[F, N]``) with the rows of ``mask`` filled by ``policy``.

    ``path`` and ``line_numbers`` (one per row) name the file and line in errors.
    """
    check_policy(policy)
    mask = np.asarray(mask, bool)
    if not mask.any():
        return values
    first = int(np.argmax(mask))
    where = {"line": int(line_numbers[first])} if line_numbers is not None else {"frame": first}
    if mask.all():
        raise FormatError(path, f"every frame is lost (the capture never tracked a face; {len(mask)} rows)")
    if policy == "error":
        raise FormatError(path, f"lost frame (tracking lost; {count_spans(mask)}); "
                          "pass --lost interpolate or --lost hold to fill them", **where)
    out = np.array(values, dtype=np.float64, copy=True)
    tracked = np.flatnonzero(~mask)
    lost = np.flatnonzero(mask)
    if policy == "hold":
        # Index of the last tracked frame at or before each lost one (the first tracked for a leading gap).
        prev = np.searchsorted(tracked, lost, side="right") - 1
        out[lost] = out[tracked[np.maximum(prev, 0)]]
        return out
    for c in range(out.shape[1]):
        out[lost, c] = np.interp(lost, tracked, out[tracked, c])  # np.interp holds the ends
    return out
