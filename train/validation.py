"""Validation metrics, accumulated over batches.

- :func:`viseme_frame_stats`: frames where V's top viseme matches the label's, and the
  bilabial (``p``: p, b, m) recall: of the frames labelled bilabial, how many V calls so.
- :func:`agreement_stats`: frames where V gives the same top viseme on two sequences
  (V(G(x, s')) vs V(x)).
- :func:`jitter`: mean squared second difference over time (frame-to-frame acceleration),
  whose ratio generated/real shows added shake.
- :class:`Tally`: sums and counts per metric, then their means.
"""

from __future__ import annotations

import torch

from facts.phonemes.visemes import BILABIAL


class Tally:
    """Running ``sum / count`` per metric name."""

    def __init__(self) -> None:
        self._sum: dict[str, float] = {}
        self._count: dict[str, float] = {}

    def add(self, name: str, total: float | torch.Tensor, count: float | torch.Tensor) -> None:
        """Add ``total`` over ``count`` items to ``name``."""
        self._sum[name] = self._sum.get(name, 0.0) + float(total)
        self._count[name] = self._count.get(name, 0.0) + float(count)

    def add_mean(self, name: str, mean: float | torch.Tensor, count: float) -> None:
        """Add a batch mean over ``count`` items."""
        self.add(name, float(mean) * count, count)

    def means(self) -> dict[str, float]:
        """Each metric's mean; metrics with a zero count are left out."""
        return {k: self._sum[k] / c for k, c in self._count.items() if c > 0}


def viseme_frame_stats(
    logits: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor
) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """``{"frame_acc": (correct, frames), "bilabial_recall": (hits, bilabial frames)}``.

    ``logits``/``targets`` are ``[B, T, 16]``; ``mask [B]`` keeps windows with viseme labels.
    """
    pred = logits.argmax(-1)[mask]
    true = targets.argmax(-1)[mask]
    bil = true == BILABIAL
    return {
        "frame_acc": ((pred == true).sum(), torch.tensor(true.numel())),
        "bilabial_recall": (((pred == BILABIAL) & bil).sum(), bil.sum()),
    }


def agreement_stats(logits_a: torch.Tensor, logits_b: torch.Tensor) -> tuple[torch.Tensor, int]:
    """Frames where both ``[B, T, K]`` logits pick the same class, and the frame count."""
    same = logits_a.argmax(-1) == logits_b.argmax(-1)
    return same.sum(), same.numel()


def jitter(x: torch.Tensor) -> torch.Tensor:
    """Mean squared second difference over time of ``x [B, T, N]`` (0 for T < 3)."""
    if x.shape[1] < 3:
        return x.new_zeros(())
    acc = x[:, 2:] - 2.0 * x[:, 1:-1] + x[:, :-2]
    return (acc.float() ** 2).mean()
