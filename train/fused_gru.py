"""A GRU layer as one autograd node with a hand-written backward, for passes differentiated once.

:func:`fused_gru` computes exactly what ``nn.GRU`` (one layer, batch first, gates r, z, n)
computes, but records a single autograd node for the whole sequence instead of a dozen per
time step. On the CPU at FACTS' sizes (batch 32-64, 30 frames, hidden 256) the recurrence's
cost is mostly per-op dispatch and autograd bookkeeping, not arithmetic, so fewer ops is most
of the gain: the forward runs seven ops per step with no graph, and the backward loops over
time with only the hidden-state matrix product inside the loop; the weight and input gradients
are then one large matrix product each over all steps (better shaped for the CPU's GEMM than
thirty small ones).

Under CPU bf16 autocast the matrix products and the gate arithmetic run in bf16, as
``nn.GRU``'s do under autocast; gradients come back in the parameters' own dtype.

A backward run with ``create_graph`` (a second derivative, as WGAN-GP's penalty takes)
recomputes the sequence with :func:`facts.train.gru.unrolled_gru`'s differentiable ops and
differentiates that, so every order of derivative is right; it is slower than running that
pass with ``nn.GRU`` directly, which is what the trainer's penalty does (``gan.gp_gru``).

Raises nothing of its own.
"""

from __future__ import annotations

from typing import Any

import torch


def fused_gru(
    x: torch.Tensor,
    h0: torch.Tensor | None,
    weight_ih: torch.Tensor,
    weight_hh: torch.Tensor,
    bias_ih: torch.Tensor,
    bias_hh: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``nn.GRU``'s ``(y [B, T, H], h_n [1, B, H])`` for ``x [B, T, I]`` from ``h0 [1, B, H]`` (or zeros).

    Differentiable once with respect to every tensor argument.
    """
    dtype = x.dtype
    if torch.is_autocast_enabled(x.device.type):
        dtype = torch.get_autocast_dtype(x.device.type)
    h = x.new_zeros(x.shape[0], weight_hh.shape[1], dtype=dtype) if h0 is None else h0[0]
    with torch.autocast(device_type=x.device.type, enabled=False):
        y = _FusedGRU.apply(x, h, weight_ih, weight_hh, bias_ih, bias_hh, dtype)
    return y, y[:, -1].unsqueeze(0)


class _FusedGRU(torch.autograd.Function):
    """The whole recurrence as one node; see the module doc."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, h0: torch.Tensor, w_ih: torch.Tensor, w_hh: torch.Tensor,
                b_ih: torch.Tensor, b_hh: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        batch, steps, _ = x.shape
        hid = w_hh.shape[1]
        xc, w_ih_c, w_hh_c = x.to(dtype), w_ih.to(dtype), w_hh.to(dtype)
        b_ih_c, b_hh_c = b_ih.to(dtype), b_hh.to(dtype)
        # Time-major buffers: each step reads and writes contiguous [B, .] slices.
        gi = torch.addmm(b_ih_c, xc.transpose(0, 1).reshape(steps * batch, -1), w_ih_c.t())
        gi = gi.view(steps, batch, 3 * hid)
        gh = torch.empty(steps, batch, 3 * hid, dtype=dtype, device=x.device)
        rz = torch.empty(steps, batch, 2 * hid, dtype=dtype, device=x.device)
        n = torch.empty(steps, batch, hid, dtype=dtype, device=x.device)
        hs = torch.empty(steps + 1, batch, hid, dtype=dtype, device=x.device)
        hs[0] = h0.to(dtype)
        w_hh_t = w_hh_c.t()
        for t in range(steps):
            h = hs[t]
            torch.addmm(b_hh_c, h, w_hh_t, out=gh[t])
            torch.add(gi[t, :, : 2 * hid], gh[t, :, : 2 * hid], out=rz[t]).sigmoid_()
            r, z = rz[t, :, :hid], rz[t, :, hid:]
            torch.addcmul(gi[t, :, 2 * hid :], r, gh[t, :, 2 * hid :], out=n[t]).tanh_()
            # h' = (1 - z) n + z h = n + z (h - n)
            torch.addcmul(n[t], z, h - n[t], out=hs[t + 1])
        ctx.save_for_backward(x, h0, w_ih, w_hh, b_ih, b_hh, gh, rz, n, hs)
        ctx.dtype = dtype
        return hs[1:].transpose(0, 1)

    @staticmethod
    def backward(ctx: Any, grad_y: torch.Tensor, *_: Any) -> tuple[torch.Tensor | None, ...]:
        x, h0, w_ih, w_hh, b_ih, b_hh, gh, rz, n, hs = ctx.saved_tensors
        inputs = (x, h0, w_ih, w_hh, b_ih, b_hh)
        dtype = ctx.dtype
        if torch.is_grad_enabled():
            return (*_differentiable_backward(inputs, grad_y, dtype, ctx.needs_input_grad), None)
        xc, w_ih, w_hh = x.to(dtype), w_ih.to(dtype), w_hh.to(dtype)
        steps, batch, hid = n.shape
        dy = grad_y.to(dtype).transpose(0, 1)  # [T, B, H], a view
        d_gi = torch.empty(steps, batch, 3 * hid, dtype=dtype, device=n.device)
        d_gh = torch.empty_like(d_gi)
        dh = torch.zeros(batch, hid, dtype=dtype, device=n.device)
        for t in range(steps - 1, -1, -1):
            dh = dh + dy[t]
            r, z = rz[t, :, :hid], rz[t, :, hid:]
            nt, h_prev, ghn = n[t], hs[t], gh[t, :, 2 * hid :]
            # d pre-activation of n: dh (1 - z) (1 - n^2)
            d_an = d_gi[t, :, 2 * hid :]
            torch.mul(dh, 1.0 - z, out=d_an).mul_(1.0 - nt * nt)
            # d pre-activation of z: dh (h - n) z (1 - z)
            torch.mul(dh, h_prev - nt, out=d_gi[t, :, hid : 2 * hid]).mul_(z * (1.0 - z))
            # d pre-activation of r: d_an W_hn-part r (1 - r)
            torch.mul(d_an, ghn, out=d_gi[t, :, :hid]).mul_(r * (1.0 - r))
            d_gh[t, :, : 2 * hid] = d_gi[t, :, : 2 * hid]
            torch.mul(d_an, r, out=d_gh[t, :, 2 * hid :])
            dh = torch.addmm(dh * z, d_gh[t], w_hh)
        needs = ctx.needs_input_grad
        flat_gi, flat_gh = d_gi.view(steps * batch, -1), d_gh.view(steps * batch, -1)
        dx = dh0 = dw_ih = dw_hh = db_ih = db_hh = None
        if needs[0]:
            dx = (flat_gi @ w_ih).view(steps, batch, -1).transpose(0, 1)
        if needs[1]:
            dh0 = dh
        if needs[2]:
            dw_ih = flat_gi.t() @ xc.transpose(0, 1).reshape(steps * batch, -1)
        if needs[3]:
            dw_hh = flat_gh.t() @ hs[:-1].reshape(steps * batch, hid)
        if needs[4]:
            db_ih = flat_gi.sum(0)
        if needs[5]:
            db_hh = flat_gh.sum(0)
        grads = (dx, dh0, dw_ih, dw_hh, db_ih, db_hh)
        return (*(g if g is None else g.to(t.dtype) for g, t in zip(grads, inputs)), None)


def _differentiable_backward(inputs: tuple[torch.Tensor, ...], grad_y: torch.Tensor, dtype: torch.dtype,
                             needs: tuple[bool, ...]) -> list[torch.Tensor | None]:
    """The input gradients as a differentiable function of ``inputs`` and ``grad_y`` (for
    ``create_graph``): the recurrence recomputed from differentiable ops, then differentiated."""
    from .gru import unrolled_gru

    wanted = [t for t, need in zip(inputs, needs) if need]
    x, h0, w_ih, w_hh, b_ih, b_hh = (t.to(dtype) for t in inputs)
    y, _ = unrolled_gru(x, h0.unsqueeze(0), w_ih, w_hh, b_ih, b_hh)
    grads = iter(torch.autograd.grad(y, wanted, grad_y.to(dtype), create_graph=True, allow_unused=True))
    out: list[torch.Tensor | None] = []
    for t, need in zip(inputs, needs):
        g = next(grads) if need else None
        out.append(torch.zeros_like(t) if need and g is None else g)
    return out
