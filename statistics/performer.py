"""A transfer run relative to a performer's reference take, for a performer the training never saw.

A performer's face sits at its own levels (brows higher, a mouth that rests more open), so a
transfer that learned the training performers' levels reads a new performer's neutral face as
some emotion and moves it by the wrong amount. Given a reference take of that performer in a
known style (their neutral take), :func:`performer_offset` is how far their face in that style
sits from the training performers' (the reference's mean minus the training frames' mean, per
control). :class:`Performer` holds the two and runs a transfer relative to them:

- :meth:`Performer.run` (:func:`on_performer`): any transfer on the take moved by the offset onto
  the training performers' face, the result moved back, ``run(x - d) + d``;
- :meth:`Performer.run_on_statistics`, for a generator on the statistics (``net.base``): moment
  matching with the reference (``transfer_by_statistics(..., reference=...)``) plus what the
  generator adds to moment matching (without its closure keeping, as the generator's base is)
  when both read ``x - d``. Moved there and back, moment matching is exactly its reference map
  but for the clip: a transfer on the statistics clips to the training range, which moved onto a
  performer whose face sits higher cuts the levels their face reaches; the reference map clips to
  the rig's range only.

Both clip the result to the rig's range and, with a lip-gap model, keep closed lips closed where
the take's own are (the transfer kept those of ``x - d``): the generator's own way when it keeps
them itself (a :class:`~facts.statistics.closure.ClosureKeeping`: one share per take, on a group
of controls), else a share per frame over every lip-gap control, as the statistics do. ``facts
transfer --model ... --reference ... --statistics ...`` runs a model through them.

Raises :class:`~facts.toolkit.errors.FactsError` for a reference that does not fit the statistics'
controls or is shorter than two frames, or a style they never saw.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from facts.toolkit.errors import FactsError

from .closure import ClosureKeeping
from .fit import StyleStatistics
from .methods import transfer_by_statistics


def performer_offset(stats: StyleStatistics, reference: np.ndarray, reference_style: Mapping[str, str]) -> np.ndarray:
    """Per control ``[N]``, the reference take's mean minus the training frames' mean in ``reference_style``
    (``{axis: label}``; axes left out are pooled over)."""
    ref = np.asarray(reference, np.float64)
    if ref.ndim != 2 or ref.shape[1] != len(stats.controls) or len(ref) < 2:
        raise FactsError(f"a reference take of shape {ref.shape} does not fit statistics of "
                         f"{len(stats.controls)} controls (frames x controls, at least two frames)")
    return ref.mean(0) - stats.moments(stats.indices(reference_style)).mean


def on_performer(
    x: np.ndarray, run: Callable[[np.ndarray], np.ndarray], stats: StyleStatistics, offset: np.ndarray
) -> np.ndarray:
    """``run`` (frames ``[T, N]`` in, the same out, float32) applied to ``x`` relative to a performer whose
    face sits ``offset`` (:func:`performer_offset`) from the training performers' (see the module doc)."""
    x = np.asarray(x, np.float64)
    d = np.asarray(offset, np.float64)
    return _finish(x, np.asarray(run((x - d).astype(np.float32)), np.float64) + d, stats)


@dataclass(frozen=True)
class Performer:
    """A performer met through a reference take: the statistics, the take (``[R, N]``), its style and
    :func:`performer_offset`."""

    stats: StyleStatistics
    reference: np.ndarray
    reference_style: Mapping[str, str]
    offset: np.ndarray

    @classmethod
    def of(cls, stats: StyleStatistics, reference: np.ndarray, reference_style: Mapping[str, str]) -> Performer:
        """The performer of ``reference`` (frames of the statistics' controls) in ``reference_style``."""
        ref = np.asarray(reference, np.float64)
        return cls(stats, ref, dict(reference_style), performer_offset(stats, ref, reference_style))

    def run(self, x: np.ndarray, transfer: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """:func:`on_performer` of ``x`` by ``transfer``."""
        return on_performer(x, transfer, self.stats, self.offset)

    def run_on_statistics(
        self,
        x: np.ndarray,
        transfer: Callable[[np.ndarray], np.ndarray],
        source: Mapping[str, str],
        target: Mapping[str, str],
        strength: float = 1.0,
        closures: ClosureKeeping | None = None,
    ) -> np.ndarray:
        """For a generator ``transfer`` on the statistics (``net.base = "moments"``, from ``source`` to
        ``target`` at ``strength``): moment matching with this reference plus what the generator adds
        to moment matching, both reading the take moved onto the training performers' face, closed lips
        kept closed the generator's way ``closures`` (None: a share per frame; module doc)."""
        x = np.asarray(x, np.float64)
        moved = (x - self.offset).astype(np.float32)
        added = (np.asarray(transfer(moved), np.float64)
                 - transfer_by_statistics(moved, self.stats, source, target, "moments", strength=strength,
                                          closures=False))
        y = transfer_by_statistics(x, self.stats, source, target, "moments", self.reference, self.reference_style,
                                   strength, closures=False) + added
        return _finish(x, y, self.stats, closures)


def _finish(x: np.ndarray, y: np.ndarray, stats: StyleStatistics, closures: ClosureKeeping | None = None
            ) -> np.ndarray:
    """``y`` clipped to the rig's range, closed lips kept closed where ``x``'s are (with a lip-gap model)
    by ``closures`` (None: a share per frame over every lip-gap control); float32."""
    if stats.value_range is not None:
        y = np.clip(y, *stats.value_range)
    if stats.lip_gap is not None:
        keeping = closures or ClosureKeeping.per_frame(stats.controls)
        y = keeping.apply(x, y, stats.lip_gap, stats.controls, stats.fps)
    return np.asarray(y, np.float32)
