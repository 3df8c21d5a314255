"""The networks an evaluation runs, behind raw-control NumPy interfaces.

- :func:`open_model` opens the model under test (a StarGAN checkpoint, run in PyTorch, or an
  exported generator ``.onnx``, run in onnxruntime) as a
  :class:`facts.export.backends.Generator`, and finds the checkpoint it came from (an
  export's model card, ``<stem>.json`` beside it, records the path) so that the run's
  classifiers and training log can be found.
- :class:`Classifier` wraps a viseme classifier V or style classifier E checkpoint: raw
  controls in, logits out, normalised with the classifier's own training statistics, run on
  non-overlapping windows of the classifier's training length (the condition it was
  trained under); its controls are picked from the model's by name, so a V trained on another
  dataset of the same rig (:mod:`facts.train.foreign_classifier`) can judge takes without audio.
- :func:`default_classifier` picks V / E from the StarGAN run's configuration when the user
  gives none.

Raises :class:`~facts.toolkit.errors.FactsError` for a checkpoint of the wrong kind, or of
another rig or frame rate, or reading controls the model lacks.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.json_input import read_json


@dataclass(frozen=True)
class ModelUnderTest:
    """The generator and where it came from."""

    generator: Any  # facts.export.backends.Generator
    checkpoint: Path | None  # the training checkpoint, when known and present
    config: dict[str, Any]  # the training configuration (empty when unknown)


def _card_checkpoint(onnx_path: Path) -> Path | None:
    card = onnx_path.with_suffix(".json")
    if not card.is_file():
        return None
    try:
        path = read_json(card, "model card")["checkpoint"]["path"]
    except (FormatError, KeyError, TypeError):
        return None
    return Path(path) if Path(path).is_file() else None


def open_model(path: str | Path, threads: int | None = None) -> ModelUnderTest:
    """Open a StarGAN checkpoint (PyTorch) or a generator export (onnxruntime)."""
    from facts.export.backends import open_generator
    from facts.train.checkpoint import read_header

    path = Path(path)
    is_onnx = path.suffix.lower() == ".onnx"
    gen = open_generator(path, "onnx" if is_onnx else "torch", threads)
    ckpt = _card_checkpoint(path) if is_onnx else path
    config: dict[str, Any] = {}
    if ckpt is not None:
        header = read_header(ckpt)
        if header["kind"] != "stargan":
            raise FactsError(f"{ckpt}: a {header['kind']} checkpoint; evaluate needs a StarGAN one")
        config = dict(header.get("config", {}))
    return ModelUnderTest(gen, ckpt, config)


def run_dir_of(checkpoint: Path | None) -> Path | None:
    """The training run folder holding ``metrics.jsonl`` (RUN/best.safetensors or RUN/checkpoints/x)."""
    if checkpoint is None:
        return None
    for folder in (checkpoint.parent, checkpoint.parent.parent):
        if (folder / "metrics.jsonl").is_file():
            return folder
    return None


class Classifier:
    """V or E from a checkpoint, on raw controls (see the module doc)."""

    def __init__(self, path: str | Path, kind: str, controls: tuple[str, ...], rig: str | None = None,
                 fps: float | None = None) -> None:
        import torch

        from facts.train.checkpoint import build_model, load_checkpoint
        from facts.train.foreign_classifier import column_map

        ckpt = load_checkpoint(path)
        if ckpt.kind != kind:
            raise FactsError(f"{path}: expected a {kind} checkpoint, this one is a {ckpt.kind}")
        controls = tuple(controls)
        # Controls are found by name, so a classifier trained on another dataset of the same rig
        # (a foreign V) reads the takes as training fed it; rig and fps are checked when given.
        index = column_map(ckpt, controls, ckpt.data.rig if rig is None else rig,
                           float(ckpt.data.fps) if fps is None else float(fps), "the model under test")
        self.index = None if index == list(range(len(controls))) else np.asarray(index, np.int64)
        self.path = Path(path)
        self.kind = kind
        self.net = build_model(ckpt)
        self.mean = torch.as_tensor(ckpt.data.mean)
        self.std = torch.as_tensor(ckpt.data.std)
        self.axes = [(n, tuple(labels)) for n, labels in ckpt.data.style_axes]
        self.window = int(ckpt.config.get("window") or 30)
        self._torch = torch

    def windows(self, values: np.ndarray) -> np.ndarray:
        """``values [F, N]`` (the model's controls) cut into non-overlapping windows of the
        classifier's own controls ``[W, T, M]`` (the tail dropped)."""
        n = values.shape[0] // self.window
        values = np.asarray(values[: n * self.window], np.float32)
        if self.index is not None:
            values = values[:, self.index]
        return values.reshape(n, self.window, -1)

    def logits(self, windows: np.ndarray) -> np.ndarray:
        """Logits for raw ``windows [W, T, N]``: ``[W, T, 16]`` for V, ``[W, C]`` for E."""
        torch = self._torch
        with torch.no_grad():
            x = (torch.from_numpy(np.array(windows, np.float32)) - self.mean) / self.std
            out = self.net(x)
        return (out[0] if isinstance(out, tuple) else out).numpy()

    def viseme_ids(self, values: np.ndarray) -> np.ndarray:
        """V's top viseme per frame for a take ``values [F, N]`` (the windowed frames only)."""
        w = self.windows(values)
        if len(w) == 0:
            return np.zeros(0, np.int64)
        return self.logits(w).argmax(-1).reshape(-1)

    def style_predictions(self, values: np.ndarray) -> np.ndarray:
        """E's label index per axis for each window of a take: int64 ``[W, A]``."""
        w = self.windows(values)
        if len(w) == 0:
            return np.zeros((0, len(self.axes)), np.int64)
        logits = self.logits(w)
        out, start = [], 0
        for _, labels in self.axes:
            out.append(logits[:, start : start + len(labels)].argmax(-1))
            start += len(labels)
        return np.stack(out, axis=1)


def default_classifier(given: str | Path | None, config: dict[str, Any], key: str) -> Path | None:
    """``given``, else the run configuration's ``key`` (viseme_checkpoint / style_checkpoint) if it exists."""
    if given:
        if not Path(given).is_file():
            raise FactsError(f"{given}: no such checkpoint")
        return Path(given)
    path = config.get(key) or ""
    return Path(path) if path and Path(path).is_file() else None
