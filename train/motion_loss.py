"""A content-keeping term for animation without audio: keep the motion of a control group.

Without audio there are no viseme targets on the data itself, and the cycle term alone lets a
generator trade the speech for the style (on real takes, jawOpen's correlation with the input
fell to 0.10). Speech lives in how the mouth MOVES, a style mostly in where it rests, so this
term compares the frame-to-frame change of the chosen controls in the input and the output
and leaves their level free: a per-style shift costs nothing, erasing or inventing motion
does. It is the relative squared error of the first temporal difference::

    L = sum (d x'_g - d x_g)^2 / (sum (d x_g)^2 + eps),    d x_t = x_{t+1} - x_t

over the group's columns ``g`` of a batch (in normalised units), so its size does not depend
on how much the data moves and ``loss.lambda_motion`` means the same on any dataset. Being a
difference it also penalises frame-to-frame noise the generator adds (the jitter ratio). The
trainer also passes the training range, since exports clamp to it (see :func:`motion_loss`).

- :func:`motion_columns` picks a rig group's columns (``mouth``, ``jaw``, ``lips``, ... or
  ``all``);
- :func:`motion_loss` computes the term;
- :func:`jitter_hinge` (``loss.lambda_jitter``): nothing up to 1.1 times the input's jitter,
  linear beyond.

Raises :class:`~facts.toolkit.errors.FactsError` for a group the rig does not have.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from facts.toolkit.errors import FactsError
from facts.toolkit.rigs import profile_of

_EPS = 1e-6


def motion_columns(rig: str, names: Sequence[str], group: str, key: str = "loss.motion_group") -> list[int]:
    """Column indices of ``group``'s controls among ``names`` (``all``: every column); ``key``
    names the setting in the error."""
    names = tuple(names)
    if group == "all":
        return list(range(len(names)))
    profile = profile_of(rig, names)
    members = set(profile.groups.get(group, ()))
    idx = [i for i, name in enumerate(names) if name in members]
    if not idx:
        known = ", ".join(sorted(g for g, m in profile.groups.items() if m))
        raise FactsError(f"{key}={group!r}: no control of rig {rig!r} is in that group "
                         f"(groups: {known}, or all)")
    return idx


def motion_loss(
    x: torch.Tensor,
    x_fake: torch.Tensor,
    columns: Sequence[int],
    low: torch.Tensor | None = None,
    high: torch.Tensor | None = None,
) -> torch.Tensor:
    """Relative squared error of the temporal difference of ``columns`` (see the module doc).

    ``x`` and ``x_fake`` are ``[B, T, N]``; a window of one frame has no motion (zero loss).
    ``low``/``high`` ``[N]`` (normalised units), when given, add the mean squared excursion of
    the columns outside that range: an export clamps its output to the training range, which
    would flatten motion kept out there (a jaw shifted below closed no longer moves).
    """
    if x.shape[1] < 2:
        return x_fake.new_zeros(())
    idx = torch.as_tensor(list(columns), device=x.device, dtype=torch.long)
    real = x.float().index_select(-1, idx)
    fake = x_fake.float().index_select(-1, idx)
    d_real = real[:, 1:] - real[:, :-1]
    d_fake = fake[:, 1:] - fake[:, :-1]
    loss = ((d_fake - d_real) ** 2).sum() / ((d_real ** 2).sum() + _EPS)
    if low is not None and high is not None:
        lo, hi = low.to(fake).index_select(0, idx), high.to(fake).index_select(0, idx)
        loss = loss + ((lo - fake).clamp_min(0) ** 2 + (fake - hi).clamp_min(0) ** 2).mean()
    return loss


def jitter_hinge(x: torch.Tensor, x_fake: torch.Tensor, allowed: float = 1.1) -> torch.Tensor:
    """How far the output's jitter (mean absolute second difference) exceeds ``allowed`` times the
    input's, ``relu(jitter(x') / jitter(x) - allowed)``: no cost up to that, then linear."""
    if x.shape[1] < 3:
        return x_fake.new_zeros(())
    second = lambda v: (v[:, 2:] - 2 * v[:, 1:-1] + v[:, :-2]).abs().mean()  # noqa: E731
    return torch.relu(second(x_fake.float()) / second(x.float()).clamp_min(1e-8) - allowed)
