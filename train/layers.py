"""Drop-in ``Dropout`` and ``LeakyReLU`` with faster training paths; the same maths.

Both subclass the ``torch.nn`` layer they replace and hold no state, so state dicts,
``isinstance`` checks and ONNX export (eval mode, where both are the ``torch.nn`` layer
itself) are unchanged.

- :class:`Dropout`: on the CPU, ``nn.Dropout`` draws its mask with ``Tensor.bernoulli_``, about
  15 ns per element, a fifth of a FACTS training step at hidden 256 (nine dropouts per network
  pass over ``[B, 30, 256]`` activations). In training on the CPU this one keeps an element
  when 32 random bits from torch's CPU generator (one ``random_`` over half as many int64
  words) are at least ``-2**31 + round(p * 2**32)``: the same Bernoulli(1 - p) keep mask and
  ``1 / (1 - p)`` scaling, the keep probability exact to 1e-8, about three times faster. It is
  seeded, saved and restored with torch's global generator like the mask it replaces. On
  bfloat16 activations (``precision=bf16``) it draws 16 bits per element instead, half the
  random words, the keep probability exact to ``2**-17`` (8e-6), far inside bf16's own
  rounding of every value it scales (``2**-9``); float32 training keeps the 32-bit mask.
  Elsewhere (CUDA, MPS, eval mode, ``p`` of 0 or 1, ``inplace``) it is ``nn.Dropout``.
- :class:`LeakyReLU`: the same values and first derivative, but its backward treats the
  activation mask as a constant (its derivative is zero almost everywhere). Autograd's own
  backward formula sends an explicit zero tensor back into the forward activations when
  the critic's gradient penalty differentiates twice, and those zeros then run through every
  decoder layer's backward matrix products; here that branch does not exist.

Raises nothing beyond what the ``torch.nn`` layers raise.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn


def keep_mask(shape: torch.Size, p: float, device: torch.device | None = None, bits: int = 32) -> torch.Tensor:
    """A float32 tensor of ``shape``: ``1 / (1 - p)`` with probability ``1 - p``, else 0.

    The random bits, ``bits`` (32 or 16) per element, come from torch's default generator for
    ``device`` (``0 < p < 1``); the keep probability is exact to ``2**-(bits + 1)``.
    """
    if bits not in (16, 32):
        raise ValueError(f"keep_mask draws 16 or 32 random bits per element, not {bits}")
    n = 1
    for d in shape:
        n *= int(d)
    per_word = 64 // bits
    words = torch.empty((n + per_word - 1) // per_word, dtype=torch.int64, device=device).random_(-(2**63), None)
    draws = words.view(torch.int32 if bits == 32 else torch.int16)[:n].view(shape).float()
    # draws >= threshold, as 0/1 without a bool tensor (bool ops are several times slower on the
    # CPU): two distinct integer-valued floats differ by at least 1, so the clamp gives 0 or 1.
    threshold = float(-(2 ** (bits - 1)) + round(p * 2**bits))
    return draws.sub_(threshold).clamp_(0.0, 1.0).mul_(1.0 / (1.0 - p))


class Dropout(nn.Dropout):
    """``nn.Dropout`` with a faster CPU training mask (see the module doc)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.inplace or not 0.0 < self.p < 1.0 or x.device.type != "cpu":
            return super().forward(x)
        bits = 16 if x.dtype == torch.bfloat16 else 32
        return x * keep_mask(x.shape, self.p, x.device, bits).to(x.dtype)


class _LeakyReLUFn(torch.autograd.Function):
    """Leaky ReLU whose backward is linear in the incoming gradient only."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, slope: float) -> torch.Tensor:
        ctx.slope = slope
        ctx.save_for_backward(x)
        return torch.nn.functional.leaky_relu(x, slope)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        (x,) = ctx.saved_tensors
        # x detached: the mask's own derivative is zero, so a double backward skips this branch.
        return torch.ops.aten.leaky_relu_backward(grad, x.detach(), ctx.slope, False), None


class LeakyReLU(nn.LeakyReLU):
    """``nn.LeakyReLU`` without the zero second-derivative branch in training (see the module doc)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.inplace or not torch.is_grad_enabled():
            return super().forward(x)
        return _LeakyReLUFn.apply(x, self.negative_slope)
