"""The recurrent layer of every network: one ``nn.GRU`` with a twice-differentiable twin path.

:class:`GRU` holds a plain single-layer, batch-first :class:`torch.nn.GRU` (so ONNX export and
cuDNN see the ordinary module and state dicts use the ordinary parameter names) and can also
run the same parameters through :func:`unrolled_gru`, a loop of elementwise and matrix ops
that autograd differentiates twice. The WGAN-GP penalty needs that second derivative, which
cuDNN's fused RNN kernel does not have (``the derivative for '_cudnn_rnn_backward' is not
implemented``); the CPU kernel has it.

Passes called without a mode (every forward of training but the penalty's) run ``nn.GRU``.

The ways the penalty pass can run the GRU (:data:`GP_GRU_MODES`):

- ``auto`` (default): ``native`` on the CPU, ``unrolled`` on CUDA and MPS;
- ``native``: ``nn.GRU`` as is (works on the CPU only);
- ``unrolled``: :func:`unrolled_gru`, identical numbers up to rounding, any device;
- ``cudnn_off``: ``nn.GRU`` inside ``torch.backends.cudnn.flags(enabled=False)`` (PyTorch's
  slower, differentiable CUDA kernel).

Raises :class:`ValueError` for an unknown mode.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from torch import nn

GP_GRU_MODES: tuple[str, ...] = ("auto", "native", "unrolled", "cudnn_off")


def unrolled_gru(
    x: torch.Tensor,
    h0: torch.Tensor | None,
    weight_ih: torch.Tensor,
    weight_hh: torch.Tensor,
    bias_ih: torch.Tensor,
    bias_hh: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """A batch-first GRU from differentiable ops, with ``nn.GRU``'s parameters and gate order.

    ``x`` is ``[B, T, I]``, ``h0`` ``[1, B, H]`` or ``None`` (zeros). Returns ``(y [B, T, H],
    h_n [1, B, H])``, equal to ``nn.GRU`` (gates r, z, n; ``n = tanh(W_in x + b_in + r *
    (W_hn h + b_hn))``; ``h' = (1 - z) * n + z * h``).
    """
    batch, steps, _ = x.shape
    hidden = weight_hh.shape[1]
    h = x.new_zeros(batch, hidden) if h0 is None else h0[0]
    # The input projection has no time dependence: one matrix product for all steps.
    gi_all = torch.nn.functional.linear(x, weight_ih, bias_ih)
    outputs = []
    for t in range(steps):
        gi = gi_all[:, t]
        gh = torch.nn.functional.linear(h, weight_hh, bias_hh)
        i_r, i_z, i_n = gi.chunk(3, dim=1)
        h_r, h_z, h_n = gh.chunk(3, dim=1)
        r = torch.sigmoid(i_r + h_r)
        z = torch.sigmoid(i_z + h_z)
        n = torch.tanh(i_n + r * h_n)
        h = (1.0 - z) * n + z * h
        outputs.append(h)
    if outputs:
        y = torch.stack(outputs, dim=1)
    else:
        y = x.new_zeros(batch, 0, hidden)
    return y, h.unsqueeze(0)


def resolve_gp_mode(mode: str, device: torch.device) -> str:
    """The concrete penalty-pass mode for ``mode`` on ``device`` (``auto`` resolved)."""
    if mode not in GP_GRU_MODES:
        raise ValueError(f"unknown GRU penalty mode {mode!r}; known: {', '.join(GP_GRU_MODES)}")
    if mode == "auto":
        return "native" if device.type == "cpu" else "unrolled"
    return mode


class GRU(nn.Module):
    """Single-layer batch-first GRU; ``forward(x, h0, mode)`` picks the kernel (see module doc)."""

    def __init__(self, input_size: int, hidden_size: int) -> None:
        super().__init__()
        self.rnn = nn.GRU(input_size, hidden_size, num_layers=1, batch_first=True)

    @property
    def hidden_size(self) -> int:
        """Width of the hidden state."""
        return self.rnn.hidden_size

    def forward(
        self, x: torch.Tensor, h0: torch.Tensor | None = None, mode: str | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Run over ``x [B, T, I]`` from ``h0 [1, B, H]``; returns ``(y [B, T, H], h_n)``.

        ``mode`` is a resolved penalty mode (``native``, ``unrolled`` or ``cudnn_off``), for a
        pass that is differentiated twice; ``None`` (every other pass) runs ``nn.GRU``.
        """
        r = self.rnn
        if mode == "unrolled":
            return unrolled_gru(x, h0, r.weight_ih_l0, r.weight_hh_l0, r.bias_ih_l0, r.bias_hh_l0)
        with _cudnn_context(mode or "native"):
            return self.rnn(x, h0)


@contextlib.contextmanager
def _cudnn_context(mode: str) -> Iterator[None]:
    if mode == "cudnn_off":
        with torch.backends.cudnn.flags(enabled=False):
            yield
    elif mode == "native":
        yield
    else:
        raise ValueError(f"unknown GRU mode {mode!r}; known: native, unrolled, cudnn_off")
