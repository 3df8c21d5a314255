"""A closure-keeping term: frames whose input lips are closed stay closed in the output.

A bilabial closure is what viewers check first in speech, and a style that holds the mouth
open (fearful, surprised) would otherwise open every closure of the input. On a blendshape
face the midline lip gap is linear in the rig's weights (``offset + raw @ coef``, exact for
the mesh; :class:`facts.evaluation.metrics.LipGap`), so it is differentiable in G's output.
This module takes those coefficients as plain numbers, since ``train`` sits below ``render``
and ``evaluation``: ``facts train stargan`` computes them from the face mesh and hands them to
the trainer as a :class:`facts.statistics.closure.LipGapModel`.

For the input frames with a gap under ``closed`` (the evaluation's closed threshold, 3 mm on
the bundled ARKit face) the term is the mean squared hinge::

    L = mean over those frames of relu((gap(x') - closed / 2) / closed)^2

so an output that keeps those lips closed with a margin (under half the threshold) costs
nothing, and opening them costs in proportion to how far. Frames open in the input are free:
the style may close or open them. Being unitless, ``loss.lambda_closure`` means the same on
any mesh scale.

- :func:`lip_gap` is the (unclamped) gap of normalised windows;
- :func:`closure_loss` computes the term.

Raises :class:`~facts.toolkit.errors.FactsError` for coefficients that do not fit the controls.
"""

from __future__ import annotations

import torch


def lip_gap(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor, offset: float, coef: torch.Tensor) -> torch.Tensor:
    """Unclamped lip gap ``[B, T]`` of normalised windows ``x [B, T, N]`` (de-normalised with ``mean``/``std``)."""
    raw = x.float() * std.to(x.device) + mean.to(x.device)
    return offset + raw @ coef.to(x.device)


def closure_loss(
    x: torch.Tensor,
    x_fake: torch.Tensor,
    mean: torch.Tensor,
    std: torch.Tensor,
    offset: float,
    coef: torch.Tensor,
    closed: float,
) -> torch.Tensor:
    """The closure-keeping term of ``x_fake`` against ``x`` (both ``[B, T, N]`` normalised; see the module doc).

    With no closed input frame in the batch it is an exact zero that still carries a gradient path.
    """
    if closed <= 0:
        raise ValueError(f"closed must be > 0, got {closed}")
    with torch.no_grad():
        shut = lip_gap(x, mean, std, offset, coef) < closed
    excess = ((lip_gap(x_fake, mean, std, offset, coef) - 0.5 * closed) / closed).clamp_min(0.0)
    m = shut.to(excess.dtype)
    return (excess.square() * m).sum() / m.sum().clamp_min(1.0)
