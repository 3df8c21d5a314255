"""Augmentation of the windows the critic reads (``gan.critic_reverse``).

Offers :func:`reversal_mask` (which windows of a batch to reverse, drawn from a seeded RNG) and
:func:`reverse_where` (those windows reversed in time). A window reversed in time keeps its
levels, spreads, autocorrelations and velocity spread, where the emotions of real takes differ,
while it is a window the critic has not seen: with a handful of training takes that gives the
critic more to learn from and less to memorise. Raises nothing of its own.
"""

from __future__ import annotations

import torch


def reversal_mask(batch: int, p: float, generator: torch.Generator, device: torch.device) -> torch.Tensor:
    """``[batch]`` booleans, each true with probability ``p``, drawn from ``generator``."""
    return torch.rand(batch, device=device, generator=generator) < p


def reverse_where(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``x [B, T, N]`` with the windows where ``mask [B]`` is true reversed along time."""
    return torch.where(mask[:, None, None], x.flip(1), x)
