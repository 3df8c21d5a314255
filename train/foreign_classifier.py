"""A viseme classifier V trained on another dataset of the same rig, driving this dataset's loss.

Takes without audio have no viseme targets, so no V can be trained on them; a V trained on
another dataset of the same rig (for example the synthetic ARKit corpus of ``facts synth``)
still reads their mouth shapes. V carries its own control list and normalisation, so
:func:`load_foreign_viseme` wraps it in :class:`ForeignInput`, which takes this dataset's
normalised windows, undoes the dataset's normalisation, picks V's controls by name and
applies V's own normalisation: ``V(((x * std_d + mean_d)[..., index] - mean_v) / std_v)``,
folded into one affine map. A V whose controls are exactly the dataset's, with the same
statistics, is returned as is.

:func:`viseme_source_line` says which V the viseme loss uses (the trainer prints it when the
dataset has no visemes of its own).

Raises :class:`~facts.toolkit.errors.FactsError`, in one line naming the checkpoint, for a
checkpoint that is not a viseme classifier, another rig, another frame rate, or controls V
reads that the dataset lacks. :func:`column_map` (those checks) also serves ``facts
evaluate``, which feeds V and E by name in the same way; :func:`input_map` (the affine map
alone) and :func:`reader_input_map` (the same as plain lists) serve G's viseme path
(:mod:`facts.train.viseme_path`).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from facts.toolkit.errors import FactsError

from .checkpoint import Checkpoint, build_model, frozen_classifier, load_checkpoint, read_header

# Frame rates closer than this are one rate (rates derived from timecodes carry float noise).
_FPS_TOLERANCE = 1e-3


class ForeignInput(nn.Module):
    """Feeds ``net`` the columns ``index`` of a window, re-normalised: ``net(x[..., index] * scale + shift)``."""

    def __init__(self, net: nn.Module, index: torch.Tensor, scale: torch.Tensor, shift: torch.Tensor) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("index", index)
        self.register_buffer("scale", scale)
        self.register_buffer("shift", shift)

    def forward(self, x: torch.Tensor, *args: Any) -> Any:
        return self.net(x.index_select(-1, self.index) * self.scale + self.shift, *args)


def column_map(ckpt: Checkpoint, controls: tuple[str, ...], rig: str, fps: float, where: str) -> list[int]:
    """The column of ``controls`` for each control the classifier reads, in its order (a
    one-line FactsError naming the checkpoint if it does not fit)."""
    what = f"this {ckpt.kind} classifier"
    if ckpt.data.rig != rig:
        raise FactsError(f"{ckpt.path}: {what} reads rig {ckpt.data.rig!r} "
                         f"({len(ckpt.data.controls)} controls), {where} is rig {rig!r}; "
                         "train it on a dataset of the same rig (e.g. facts synth for ARKit)")
    if abs(float(ckpt.data.fps) - float(fps)) > _FPS_TOLERANCE:
        raise FactsError(f"{ckpt.path}: {what} was trained at {ckpt.data.fps:g} fps, "
                         f"{where} is at {fps:g} fps; build the dataset with --fps {ckpt.data.fps:g}")
    where_col = {name: i for i, name in enumerate(controls)}
    missing = [c for c in ckpt.data.controls if c not in where_col]
    if missing:
        more = f" and {len(missing) - 6} more" if len(missing) > 6 else ""
        raise FactsError(f"{ckpt.path}: {where} lacks {len(missing)} control(s) {what} reads: "
                         f"{', '.join(missing[:6])}{more}")
    return [where_col[c] for c in ckpt.data.controls]


def input_map(ckpt: Checkpoint, store: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """``(index, scale, shift)`` with which V reads ``store``'s normalised controls ``x`` as
    ``V(x[..., index] * scale + shift)``; None when V's controls and statistics are the store's."""
    controls = tuple(store.control_names)
    index = column_map(ckpt, controls, str(store.rig), float(store.fps), f"dataset {store.path}")
    idx = torch.as_tensor(index, dtype=torch.long)
    mean_d = torch.as_tensor(store.mean, dtype=torch.float32)[idx]
    std_d = torch.as_tensor(store.std, dtype=torch.float32)[idx]
    mean_v = torch.as_tensor(ckpt.data.mean, dtype=torch.float32)
    std_v = torch.as_tensor(ckpt.data.std, dtype=torch.float32)
    if index == list(range(len(controls))) and torch.equal(mean_d, mean_v) and torch.equal(std_d, std_v):
        return None
    # x_raw = x * std_d + mean_d; V wants (x_raw - mean_v) / std_v.
    return idx, std_d / std_v, (mean_d - mean_v) / std_v


def reader_input_map(ckpt: Checkpoint, store: Any) -> tuple[list[int], list[float], list[float]]:
    """``(index, scale, shift)`` with which V reads ``store``'s normalised controls ``x``:
    ``V(x[..., index] * scale + shift)`` (V's controls picked by name, V's normalisation), as
    plain lists for G's spec (:class:`~facts.train.networks.VisemeReader`)."""
    mapping = input_map(ckpt, store)
    if mapping is None:
        n = len(store.control_names)
        return list(range(n)), [1.0] * n, [0.0] * n
    index, scale, shift = mapping
    return index.tolist(), scale.tolist(), shift.tolist()


def load_foreign_viseme(path: str, store: Any, device: torch.device) -> nn.Module:
    """V from ``path``, frozen, fed from ``store``'s normalised windows (see the module doc)."""
    ckpt = load_checkpoint(path)
    if ckpt.kind != "viseme":
        raise FactsError(f"{path}: viseme_checkpoint must be a viseme checkpoint, this one is a {ckpt.kind}")
    net: nn.Module = build_model(ckpt)
    mapping = input_map(ckpt, store)
    if mapping is not None:
        net = ForeignInput(net, *mapping)
    return frozen_classifier(net, device)


def viseme_source_line(path: str, store: Any) -> str:
    """One line saying which V drives the viseme loss on ``store`` and what it was trained on."""
    header = read_header(path)
    d = header.get("data", {})
    return (f"dataset {store.path} has no visemes of its own: the viseme loss uses V from {path} "
            f"(trained on dataset {str(d.get('dataset_fingerprint'))[:12]}, rig {d.get('rig')}, "
            f"{len(d.get('controls', []))} controls, step {header.get('step')})")
