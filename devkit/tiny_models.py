"""Tiny random-weight facts checkpoints for export, transfer and live tests and benchmarks (no training).

Raises what :func:`facts.train.checkpoint.save_checkpoint` raises.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from facts.toolkit.arkit import ARKIT_52
from facts.train.checkpoint import DataInfo, save_checkpoint
from facts.train.networks import GeneratorOptions, NetSpec, build_network

AXES = (("emotion", ("happy", "neutral", "sad")), ("actor", ("A", "B")))


def data_info(controls: tuple[str, ...] = ARKIT_52, fps: float = 60.0) -> DataInfo:
    """Plausible ARKit statistics: values in 0..1."""
    n = len(controls)
    rng = np.random.default_rng(0)
    return DataInfo(
        controls=controls, rig="arkit", fps=fps, style_axes=AXES,
        mean=rng.uniform(0.1, 0.3, n).astype(np.float32), std=rng.uniform(0.05, 0.2, n).astype(np.float32),
        minimum=np.zeros(n, np.float32), maximum=np.ones(n, np.float32), fingerprint="test-dataset",
    )


def make_checkpoint(path: Path, kind: str = "stargan", hidden: int = 16, blocks: int = 1, seed: int = 0) -> Path:
    """A checkpoint of ``kind`` (stargan, viseme, style) with random weights (``blocks`` residual
    blocks in the encoder and in the decoder; the paper has 2)."""
    torch.manual_seed(seed)
    info = data_info()
    sizes = tuple(len(labels) for _, labels in info.style_axes)
    net_kind = {"stargan": "generator", "viseme": "viseme", "style": "style"}[kind]
    spec = NetSpec(kind=net_kind, n_controls=len(info.controls), axis_sizes=sizes, hidden=hidden,
                   enc_blocks=blocks, dec_blocks=blocks)
    net = build_network(spec)
    part = {"stargan": "generator", "viseme": "viseme", "style": "style"}[kind]
    return save_checkpoint(path, kind, {part: net}, info, {"test": True}, step=7)


def style_generator_checkpoint(path: Path, **options: Any) -> Path:
    """A random-weight generator checkpoint with ``style_to_output`` and the other
    :class:`GeneratorOptions` in ``options``, its per-label shift (and any viseme map) nonzero so
    that export parity tests that path."""
    torch.manual_seed(0)
    info = data_info()
    sizes = tuple(len(labels) for _, labels in info.style_axes)
    spec = NetSpec(kind="generator", n_controls=len(info.controls), axis_sizes=sizes, hidden=16, enc_blocks=1,
                   dec_blocks=1, generator=GeneratorOptions(style_to_output=True, **options))
    net = build_network(spec)
    with torch.no_grad():
        net.style_shift.weight.normal_(0.0, 0.5)
        if getattr(net, "reader", None) is not None:
            for param in net.viseme_map.parameters():
                param.normal_(0.0, 0.2)
    return save_checkpoint(path, "stargan", {"generator": net}, info, {"test": True}, step=1)
