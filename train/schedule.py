"""The learning rate as a pure function of the step (so a resumed run needs no scheduler state).

:func:`lr_at` gives linear warm-up over ``warmup_steps``, a constant rate, then linear decay to
zero from ``decay_start * total_steps`` to ``total_steps`` (StarGAN decays over the last half).
:func:`set_lr` writes it into optimisers.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch


def lr_at(step: int, base_lr: float, total_steps: int, warmup_steps: int = 0, decay_start: float = 0.5) -> float:
    """The learning rate for training step ``step`` (0-based) of ``total_steps``."""
    if warmup_steps > 0 and step < warmup_steps:
        return base_lr * (step + 1) / warmup_steps
    start = int(round(decay_start * total_steps))
    if decay_start >= 1.0 or step < start or total_steps <= start:
        return base_lr
    frac = (step - start) / (total_steps - start)
    return base_lr * max(0.0, 1.0 - frac)


def set_lr(optimizers: Iterable[torch.optim.Optimizer], lr: float) -> None:
    """Set every parameter group of every optimiser to ``lr``."""
    for opt in optimizers:
        for group in opt.param_groups:
            group["lr"] = lr
