"""Per-control normalisation statistics, computed streaming, and the normaliser they give.

:class:`RunningStats` takes one take at a time and keeps, per control, the frame count,
mean and sum of squared deviations in float64, merged with Chan et al.'s parallel update
(exact for any number of takes, and free of the cancellation that plain sums of squares
suffer when a control's mean is large against its spread), plus the running min and max.
Memory is ``O(controls)`` whatever the corpus size.

:class:`Normaliser` holds float32 ``mean``, ``std``, ``min``, ``max``. ``std`` is the
population standard deviation floored at :data:`STD_FLOOR` (``1e-3``): a control that
barely moves in the training split (a blink channel on a rig without eyes, a constant
``tongueOut``) would otherwise be divided by ~0 and turn noise into huge values. ``min`` /
``max`` are the training split's range, which the exporter clamps generated values to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facts.toolkit.errors import FactsError

STD_FLOOR = 1e-3


@dataclass(frozen=True)
class Normaliser:
    """float32 ``[N]`` statistics; ``normalise`` / ``denormalise`` map raw units <-> z-scores."""

    mean: np.ndarray
    std: np.ndarray
    min: np.ndarray
    max: np.ndarray

    def normalise(self, x: np.ndarray) -> np.ndarray:
        """``(x - mean) / std`` as float32."""
        return ((np.asarray(x, np.float32) - self.mean) / self.std).astype(np.float32)

    def denormalise(self, z: np.ndarray) -> np.ndarray:
        """``z * std + mean`` as float32 (raw rig units)."""
        return (np.asarray(z, np.float32) * self.std + self.mean).astype(np.float32)


class RunningStats:
    """Streaming per-control count, mean, M2, min and max over ``[frames, N]`` blocks."""

    def __init__(self, n_controls: int) -> None:
        self.count = 0
        self.mean = np.zeros(n_controls, np.float64)
        self.m2 = np.zeros(n_controls, np.float64)
        self.min = np.full(n_controls, np.inf, np.float64)
        self.max = np.full(n_controls, -np.inf, np.float64)

    def update(self, block: np.ndarray) -> None:
        """Fold in a ``[frames, N]`` block (one take)."""
        x = np.asarray(block, np.float64)
        n = x.shape[0]
        if n == 0:
            return
        m = x.mean(axis=0)
        m2 = ((x - m) ** 2).sum(axis=0)
        total = self.count + n
        delta = m - self.mean
        self.mean += delta * (n / total)
        self.m2 += m2 + delta**2 * (self.count * n / total)
        self.count = total
        np.minimum(self.min, x.min(axis=0), out=self.min)
        np.maximum(self.max, x.max(axis=0), out=self.max)

    def std(self) -> np.ndarray:
        """Population standard deviation (float64), unfloored."""
        return np.sqrt(self.m2 / max(self.count, 1))

    def normaliser(self, floor: float = STD_FLOOR) -> Normaliser:
        """The :class:`Normaliser` of everything seen; :class:`FactsError` if nothing was."""
        if self.count == 0:
            raise FactsError("no training frames to compute normalisation statistics from")
        return Normaliser(
            mean=self.mean.astype(np.float32),
            std=np.maximum(self.std(), floor).astype(np.float32),
            min=self.min.astype(np.float32),
            max=self.max.astype(np.float32),
        )
