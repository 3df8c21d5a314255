"""An exponential moving average of a network's weights (optional for the generator).

:class:`EMA` keeps a frozen copy whose parameters follow ``ema = d * ema + (1 - d) * live``
after each :meth:`EMA.update`; buffers are copied. Its ``state_dict`` is the copy's, so
checkpoints store it like any network.
"""

from __future__ import annotations

import copy

import torch
from torch import nn


class EMA:
    """Moving average of ``model``'s weights with decay ``decay`` (0 < decay < 1)."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"EMA decay must be in (0, 1), got {decay}")
        self.decay = decay
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Move the average toward ``model``'s current weights."""
        for avg, live in zip(self.model.parameters(), model.parameters(), strict=True):
            avg.lerp_(live.detach(), 1.0 - self.decay)
        for avg, live in zip(self.model.buffers(), model.buffers(), strict=True):
            avg.copy_(live)

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The averaged network's state dict."""
        return self.model.state_dict()

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore the averaged weights."""
        self.model.load_state_dict(state)
