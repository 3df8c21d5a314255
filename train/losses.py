"""The training losses of FACTS (paper Section 2.2) and the target-style sampler.

- Discriminator: Wasserstein critic with gradient penalty (:func:`gradient_penalty`, always in
  fp32) plus per-axis cross-entropy on the real data's styles (:func:`discriminator_loss`).
- Generator: adversarial term, cross-entropy of D's classifier on the target style, cycle
  consistency ``G(G(x, s'), s)`` vs ``x`` with L2 (the paper; StarGAN used L1), and the mouth
  term (:func:`generator_loss`): ``viseme`` (the paper's viseme-preserving loss,
  :func:`viseme_preserving_loss`), ``cosine`` (NSPVD's mouth loss, :func:`cosine_mouth_loss`)
  or ``none``; optionally an identity term ``L1(G(x, s), x)`` with the window's own style
  (:func:`identity_loss`, StarGAN v1's and CycleGAN's, not the paper's).
- :func:`gradient_norms_at` measures each weighted term's gradient at G's output (diagnostics).
- Classifiers: :func:`soft_cross_entropy` (per frame, soft targets, optional per-viseme
  weights and a frame mask) and :func:`style_cross_entropy` (per axis, averaged).
- :func:`sample_target_styles` draws new values on chosen style axes per window.

Raises :class:`ValueError` for an unknown mouth loss or target mode.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from .networks import split_axes

MOUTH_LOSSES: tuple[str, ...] = ("viseme", "cosine", "none")
TARGET_MODES: tuple[str, ...] = ("one", "all")


def soft_cross_entropy(
    logits: torch.Tensor,
    targets: torch.Tensor,
    weights: torch.Tensor | None = None,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean over frames of ``-sum_k w_k p_k log softmax(logits)_k``.

    ``logits`` and ``targets`` are ``[B, T, K]`` (targets are probabilities); ``weights [K]``
    scales each class's term (e.g. up-weighting bilabials); ``mask [B]`` or ``[B, T]`` (bool)
    keeps only some frames. With no frame kept the loss is an exact zero that still carries a
    gradient path.
    """
    logp = F.log_softmax(logits.float(), dim=-1)
    t = targets.float()
    if weights is not None:
        t = t * weights.to(t)
    per_frame = -(t * logp).sum(dim=-1)
    if mask is None:
        return per_frame.mean()
    m = mask.to(per_frame.dtype)
    if m.dim() == 1:
        m = m[:, None].expand_as(per_frame)
    return (per_frame * m).sum() / m.sum().clamp_min(1.0)


def style_cross_entropy(logits: torch.Tensor, styles: torch.Tensor, axis_sizes: tuple[int, ...]) -> torch.Tensor:
    """Cross-entropy per style axis of ``logits [B, C]`` against labels ``styles [B, A]``, averaged over axes."""
    parts = split_axes(logits.float(), axis_sizes)
    losses = [F.cross_entropy(p, styles[:, a]) for a, p in enumerate(parts)]
    return torch.stack(losses).mean()


def style_accuracy(logits: torch.Tensor, styles: torch.Tensor, axis_sizes: tuple[int, ...]) -> torch.Tensor:
    """Per-axis accuracy ``[A]`` of ``logits [B, C]`` against ``styles [B, A]``."""
    parts = split_axes(logits, axis_sizes)
    return torch.stack([(p.argmax(-1) == styles[:, a]).float().mean() for a, p in enumerate(parts)])


def gradient_penalty(
    critic: Callable[[torch.Tensor], torch.Tensor],
    real: torch.Tensor,
    fake: torch.Tensor,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """WGAN-GP: ``mean((||grad_x critic(x_hat)||_2 - 1)^2)`` on random interpolates.

    One interpolation weight per window. Computed in fp32 with autocast off (the penalty's
    second derivative is too noisy in bf16). ``critic`` maps ``[B, T, N] -> [B]`` and must be
    twice differentiable (see :mod:`facts.train.gru`).
    """
    real = real.detach().float()
    fake = fake.detach().float()
    alpha = torch.rand(real.shape[0], 1, 1, device=real.device, generator=generator)
    x_hat = (alpha * real + (1.0 - alpha) * fake).requires_grad_(True)
    with torch.autocast(device_type=real.device.type, enabled=False):
        score = critic(x_hat).float()
        (grad,) = torch.autograd.grad(score.sum(), x_hat, create_graph=True)
    norms = grad.flatten(1).norm(2, dim=1)
    return ((norms - 1.0) ** 2).mean()


@dataclass(frozen=True)
class LossWeights:
    """Every weight of the objective (StarGAN's defaults; the terms after ``ident`` are not the
    paper's): :meth:`weigh` applies them, to D's terms and to each of G's."""

    cls: float = 1.0
    cyc: float = 10.0
    gp: float = 10.0
    mouth: float = 1.0
    ident: float = 0.0
    src: float = 1.0
    motion: float = 0.0
    closure: float = 0.0
    residual: float = 0.0
    jitter: float = 0.0

    def weigh(self, term: str, value: torch.Tensor) -> torch.Tensor:
        """``value`` times the weight of the term named ``term`` (``id`` is weighed by ``ident``)."""
        return getattr(self, "ident" if term == "id" else term) * value


def loss_weights(loss: Any) -> LossWeights:
    """The :class:`LossWeights` of a ``loss`` config section (its ``lambda_*`` keys)."""
    return LossWeights(cls=loss.lambda_cls, cyc=loss.lambda_cyc, gp=loss.lambda_gp, mouth=loss.lambda_mouth,
                       ident=loss.lambda_id, src=loss.lambda_src, motion=loss.lambda_motion,
                       closure=loss.lambda_closure, residual=loss.lambda_residual,
                       jitter=loss.lambda_jitter)


def discriminator_loss(
    d_real: tuple[torch.Tensor, torch.Tensor],
    d_fake_critic: torch.Tensor,
    real_styles: torch.Tensor,
    axis_sizes: tuple[int, ...],
    penalty: torch.Tensor,
    w: LossWeights,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``-E[D(x)] + E[D(G(x, s'))] + lambda_gp GP + lambda_cls CE(D_cls(x), s)``.

    ``d_real`` is D's ``(critic, logits)`` on real windows. Returns the total and its parts.
    """
    critic_real, logits_real = d_real
    adv = d_fake_critic.float().mean() - critic_real.float().mean()
    cls = style_cross_entropy(logits_real, real_styles, axis_sizes)
    total = adv + w.weigh("gp", penalty) + w.weigh("cls", cls)
    return total, {"d_adv": adv.detach(), "d_gp": penalty.detach(), "d_cls": cls.detach(),
                   "wasserstein": -adv.detach()}


def cycle_loss(x: torch.Tensor, x_cycle: torch.Tensor) -> torch.Tensor:
    """Mean squared error (the paper's L2 choice) between ``x`` and its reconstruction."""
    return F.mse_loss(x_cycle.float(), x.float())


def identity_loss(x: torch.Tensor, x_same: torch.Tensor) -> torch.Tensor:
    """Mean absolute difference between ``x`` and ``G(x, s)`` with ``x``'s own style ``s``."""
    return (x_same.float() - x.float()).abs().mean()


def source_style_loss(logits: torch.Tensor, styles: torch.Tensor, axis_sizes: tuple[int, ...]) -> torch.Tensor:
    """Per-frame style cross-entropy of ``logits [B, T, C]`` against each window's labels ``styles [B, A]``."""
    b, t, c = logits.shape
    return style_cross_entropy(logits.reshape(b * t, c), styles.repeat_interleave(t, dim=0), axis_sizes)


def gradient_norms_at(terms: dict[str, torch.Tensor], output: torch.Tensor) -> dict[str, torch.Tensor]:
    """``{name: ||d term / d output||_2}`` for each (weighted) loss term, graphs kept.

    Terms that do not depend on ``output`` give 0. Used to see which term drives G.
    """
    out: dict[str, torch.Tensor] = {}
    for name, term in terms.items():
        if not term.requires_grad:
            out[name] = output.new_zeros(())
            continue
        (g,) = torch.autograd.grad(term, output, retain_graph=True, allow_unused=True)
        out[name] = output.new_zeros(()) if g is None else g.detach().float().norm()
    return out


def viseme_preserving_loss(
    v_real_logits: torch.Tensor, v_fake_logits: torch.Tensor, weights: torch.Tensor | None = None
) -> torch.Tensor:
    """Cross-entropy of V(G(x, s')) against V(x)'s probabilities (detached soft targets)."""
    targets = F.softmax(v_real_logits.detach().float(), dim=-1)
    return soft_cross_entropy(v_fake_logits, targets, weights)


def cosine_mouth_loss(
    x: torch.Tensor, x_fake: torch.Tensor, mouth: Sequence[int], mean: torch.Tensor, std: torch.Tensor
) -> torch.Tensor:
    """NSPVD's mouth loss: ``1 - cos`` between the mouth controls of ``x`` and ``x'`` per frame.

    Vectors are compared in the rig's own units (de-normalised with ``mean``/``std``), where
    zero is the neutral face, so the cosine measures the mouth's shape, not its offset from the
    training mean.
    """
    idx = torch.as_tensor(list(mouth), device=x.device, dtype=torch.long)
    m, s = mean.to(x.device)[idx], std.to(x.device)[idx]
    a = x.float()[..., idx] * s + m
    b = x_fake.float()[..., idx] * s + m
    return (1.0 - F.cosine_similarity(a, b, dim=-1, eps=1e-6)).mean()


def generator_terms(
    d_fake: tuple[torch.Tensor, torch.Tensor],
    target_styles: torch.Tensor,
    axis_sizes: tuple[int, ...],
    x: torch.Tensor,
    x_cycle: torch.Tensor,
    mouth_term: torch.Tensor,
    w: LossWeights,
    x_same: torch.Tensor | None = None,
    more: Iterable[tuple[str, torch.Tensor]] = (),
) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """The weighted terms of G's objective (``adv``, ``cls``, ``cyc``, ``mouth``, ``id`` when
    ``x_same = G(x, s)`` is given, then each ``(name, value)`` of ``more``: ``src``, ``motion``,
    ``closure``, unweighted, taken in order after the others) and their unweighted, detached
    values for logging (``g_<name>``)."""
    critic_fake, logits_fake = d_fake
    adv = -critic_fake.float().mean()
    cls = style_cross_entropy(logits_fake, target_styles, axis_sizes)
    cyc = cycle_loss(x, x_cycle)
    terms = {"adv": adv, "cls": w.weigh("cls", cls), "cyc": w.weigh("cyc", cyc),
             "mouth": w.weigh("mouth", mouth_term.float())}
    parts = {"g_adv": adv.detach(), "g_cls": cls.detach(), "g_cyc": cyc.detach(), "g_mouth": mouth_term.detach()}
    if x_same is not None:
        ident = identity_loss(x, x_same)
        terms["id"] = w.weigh("id", ident)
        parts["g_id"] = ident.detach()
    for name, value in more:
        terms[name] = w.weigh(name, value)
        parts[f"g_{name}"] = value.detach()
    return terms, parts


def generator_loss(
    d_fake: tuple[torch.Tensor, torch.Tensor],
    target_styles: torch.Tensor,
    axis_sizes: tuple[int, ...],
    x: torch.Tensor,
    x_cycle: torch.Tensor,
    mouth_term: torch.Tensor,
    w: LossWeights,
    x_same: torch.Tensor | None = None,
    more: Iterable[tuple[str, torch.Tensor]] = (),
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``-E[D(x')] + lambda_cls CE(D_cls(x'), s') + lambda_cyc L2 + lambda_mouth mouth [+ lambda_id L1]``
    plus each of ``more``'s terms by its weight (see :func:`generator_terms`).

    ``mouth_term`` is the already computed mouth loss (zero for ``none``); ``x_same`` is
    ``G(x, s)`` for the identity term (None: none). Returns the total and its parts.
    """
    terms, parts = generator_terms(d_fake, target_styles, axis_sizes, x, x_cycle, mouth_term, w, x_same, more)
    return sum(terms.values()), parts


def mouth_loss(
    kind: str,
    x: torch.Tensor,
    x_fake: torch.Tensor,
    *,
    viseme_net: nn.Module | None = None,
    viseme_weights: torch.Tensor | None = None,
    mouth: Sequence[int] = (),
    mean: torch.Tensor | None = None,
    std: torch.Tensor | None = None,
) -> torch.Tensor:
    """The configured mouth term between real ``x`` and generated ``x_fake``.

    ``viseme`` needs ``viseme_net`` (frozen, in eval mode: its targets on ``x`` are computed
    without gradient); ``cosine`` needs ``mouth`` indices and the normalisation statistics.
    """
    if kind == "none":
        return x_fake.new_zeros(())
    if kind == "viseme":
        if viseme_net is None:
            raise ValueError("the viseme mouth loss needs a viseme classifier")
        with torch.no_grad():
            real_logits, _ = viseme_net(x)
        fake_logits, _ = viseme_net(x_fake)
        return viseme_preserving_loss(real_logits, fake_logits, viseme_weights)
    if kind == "cosine":
        if not mouth or mean is None or std is None:
            raise ValueError("the cosine mouth loss needs mouth control indices and mean/std")
        return cosine_mouth_loss(x, x_fake, mouth, mean, std)
    raise ValueError(f"unknown mouth loss {kind!r}; known: {', '.join(MOUTH_LOSSES)}")


def sample_target_styles(
    styles: torch.Tensor,
    axis_sizes: tuple[int, ...],
    change: Sequence[int],
    mode: str,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """New label indices ``[B, A]`` from the real ``styles [B, A]``.

    ``change`` lists the axes that may change. ``one``: per window, one of them (chosen at
    random) gets a different label; ``all``: each of them is redrawn uniformly (it may keep
    its label, as in StarGAN). Axes with one label never change.
    """
    if mode not in TARGET_MODES:
        raise ValueError(f"unknown target mode {mode!r}; known: {', '.join(TARGET_MODES)}")
    out = styles.clone()
    axes = [a for a in change if axis_sizes[a] > 1]
    if not axes:
        return out
    b, dev = styles.shape[0], styles.device
    if mode == "all":
        for a in axes:
            out[:, a] = torch.randint(axis_sizes[a], (b,), device=dev, generator=generator)
        return out
    pick = torch.randint(len(axes), (b,), device=dev, generator=generator)
    for j, a in enumerate(axes):
        # A label other than the current one: shift by 1..n-1 modulo n.
        shift = torch.randint(1, axis_sizes[a], (b,), device=dev, generator=generator)
        new = (styles[:, a] + shift) % axis_sizes[a]
        out[:, a] = torch.where(pick == j, new, styles[:, a])
    return out
