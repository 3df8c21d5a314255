"""Export wrappers: a trained network plus its data contract, as one traceable module.

An engine feeds raw rig values, so the exported graph normalises its input with the training
statistics, runs the network and, for the generator, de-normalises and clamps the output to
each control's training range (for a G on a statistical base, widened to the input's own span,
as the statistics clip). Each wrapper's ``forward`` is exactly what the ONNX graph
computes, which is what the parity check compares against.

- :class:`GeneratorGraph` ``(controls [B,T,N] raw, style [B,C]) -> controls_out [B,T,N] raw``
  (ONNX needs distinct names for a graph's values, so the output cannot also be ``controls``);
- :class:`VisemeGraph` ``controls -> viseme_logits [B,T,16]``;
- :class:`StyleGraph` ``controls -> style_logits [B,C]`` (per-axis logits concatenated);
- streaming variants (``streaming=True``) add ``state_in [1,B,S]`` and return ``state_out``,
  so an engine can feed a few frames at a time with the same result as one pass (``S``, the
  wrapper's ``hidden``: the GRU's hidden size; for a generator with a causal viseme path also
  V's state and its last viseme probabilities).

:func:`graph_for` builds the right wrapper from a checkpoint; it raises
:class:`~facts.toolkit.errors.FactsError` when the checkpoint holds no such network.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from facts.toolkit.errors import FactsError
from facts.train.checkpoint import Checkpoint, build_model
from facts.train.statistics_path import clip_to_span

from .model_card import WHAT

_KIND_FOR = {"generator": "stargan", "viseme": "viseme", "style-classifier": "style"}


@dataclass(frozen=True)
class GraphIO:
    """Input and output names of an exported graph, in order."""

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]


class _Normalised(nn.Module):
    def __init__(self, net: nn.Module, ckpt: Checkpoint) -> None:
        super().__init__()
        self.net = net.eval()
        d = ckpt.data
        self.register_buffer("mean", torch.as_tensor(d.mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(d.std, dtype=torch.float32))
        self.register_buffer("lo", torch.as_tensor(d.minimum, dtype=torch.float32))
        self.register_buffer("hi", torch.as_tensor(d.maximum, dtype=torch.float32))
        self.hidden = int(net.spec.hidden)

    def norm(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


class GeneratorGraph(_Normalised):
    """G in raw units: normalise, transfer, de-normalise, clamp to the training range (for a G on a
    statistical base, widened to the input's own span, as the statistics clip; with a closure
    keeper, closed lips are then kept closed again)."""

    def __init__(self, net: nn.Module, ckpt: Checkpoint, streaming: bool = False) -> None:
        super().__init__(net, ckpt)
        self.streaming = streaming
        # A causal viseme path streams more than the GRU's state (V's state and its last probabilities).
        self.hidden = int(net.state_size)

    def forward(self, controls: torch.Tensor, style: torch.Tensor, state_in: torch.Tensor | None = None):
        xn = self.norm(controls)
        y, h = self.net(xn, style, state_in)
        y = y * self.std + self.mean
        if getattr(self.net, "base", None) is not None:
            # A G on the statistics clips as they do: a take reaching past the training range keeps its own span.
            out = clip_to_span(y, controls, self.lo, self.hi)
        else:
            # ONNX Clip takes scalar bounds only; per-control bounds need Min and Max.
            out = torch.maximum(torch.minimum(y, self.hi), self.lo)
        if getattr(self.net, "closures", None) is not None:
            # The clamp can reopen lips the network closed (a closing control cut at its bound):
            # closed again, as the statistics do after their clip; a blend toward the input stays in range.
            out = self.net.closures(xn, self.norm(out)) * self.std + self.mean
        return (out, h) if self.streaming else out


class VisemeGraph(_Normalised):
    """V in raw units: per-frame viseme logits."""

    def __init__(self, net: nn.Module, ckpt: Checkpoint, streaming: bool = False) -> None:
        super().__init__(net, ckpt)
        self.streaming = streaming

    def forward(self, controls: torch.Tensor, state_in: torch.Tensor | None = None):
        logits, h = self.net(self.norm(controls), state_in)
        return (logits, h) if self.streaming else logits


class StyleGraph(_Normalised):
    """E in raw units: per-axis style logits of the whole input, concatenated."""

    def forward(self, controls: torch.Tensor) -> torch.Tensor:
        return self.net(self.norm(controls))


def graph_for(ckpt: Checkpoint, what: str, streaming: bool = False) -> tuple[nn.Module, GraphIO]:
    """The export wrapper for ``what`` (``generator``, ``viseme``, ``style-classifier``)."""
    if what not in WHAT:
        raise FactsError(f"unknown --what {what!r}; choose one of {', '.join(WHAT)}")
    if ckpt.kind != _KIND_FOR[what]:
        raise FactsError(
            f"{ckpt.path}: a {ckpt.kind} checkpoint has no {what} network "
            f"(export --what {next(w for w, k in _KIND_FOR.items() if k == ckpt.kind)})"
        )
    net = build_model(ckpt)
    state = ("state_in",) if streaming else ()
    state_out = ("state_out",) if streaming else ()
    if what == "generator":
        if streaming and getattr(net, "source_pool", "frame") == "sequence":
            raise FactsError(f"{ckpt.path}: this generator pools the source style over the whole take "
                             "(net.source_pool = sequence); it has no streaming variant, export it without --streaming")
        if streaming and getattr(net, "base", None) is not None:
            raise FactsError(f"{ckpt.path}: this generator starts from the statistics' transfer of the whole take "
                             "(net.base); it has no streaming variant, export it without --streaming")
        if streaming and getattr(net, "reader", None) is not None and not net.viseme_causal:
            raise FactsError(f"{ckpt.path}: this generator reads the visemes of frames ahead (net.viseme_path); "
                             "it has no streaming variant: export it without --streaming, or train one with "
                             "net.viseme_causal=true and a causal V (net.viseme_lookahead=0)")
        return GeneratorGraph(net, ckpt, streaming), GraphIO(("controls", "style") + state,
                                                            ("controls_out",) + state_out)
    if what == "viseme":
        return VisemeGraph(net, ckpt, streaming), GraphIO(("controls",) + state, ("viseme_logits",) + state_out)
    if streaming:
        raise FactsError("the style classifier pools over the whole window; it has no streaming variant")
    return StyleGraph(net, ckpt), GraphIO(("controls",), ("style_logits",))
