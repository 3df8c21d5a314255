"""``facts train viseme``: the viseme classifier V (paper Section 2.2.1).

V learns per-frame viseme probabilities from animation alone, on every style, so that it
measures mouth shape independently of emotion and speaker. The loss is the soft-target
cross-entropy against the dataset's audio-derived viseme probabilities, on windows whose take
has them (optional per-viseme weights, e.g. ``loss.viseme_weights = {p = 3.0}``). Validation
reports the frame accuracy, the bilabial recall and the loss; ``best.safetensors`` follows
the frame accuracy.

Options against style cues (off by default, as in the paper): ``net.viseme_lookahead`` lets
V's output at frame t read a few frames ahead (styles that move the lips a little later or
earlier than the audio), stored in V's spec so the viseme term, evaluation and export read the
same; ``loss.viseme_smoothing`` smooths the targets.

Raises :class:`~facts.toolkit.errors.FactsError` when the dataset has no viseme labels.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch

from facts.phonemes.visemes import N_VISEMES, VISEMES
from facts.toolkit.errors import FactsError

from .config import TrainConfig
from .losses import soft_cross_entropy
from .networks import NetSpec, VisemeClassifier
from .trainer import Trainer, net_spec
from .validation import Tally, viseme_frame_stats


def viseme_weight_vector(weights: dict[str, float], device: torch.device) -> torch.Tensor | None:
    """``[16]`` class weights from ``{viseme name: weight}`` (others 1); ``None`` when empty."""
    if not weights:
        return None
    w = torch.ones(N_VISEMES)
    for name, value in weights.items():
        if name not in VISEMES:
            raise FactsError(f"loss.viseme_weights: unknown viseme {name!r}; known: {' '.join(VISEMES)}")
        if value < 0:
            raise FactsError(f"loss.viseme_weights.{name}: weights must not be negative, got {value}")
        w[VISEMES.index(name)] = value
    return w.to(device)


def viseme_spec(cfg: TrainConfig, store: Any) -> NetSpec:
    """V's :class:`NetSpec`, with ``net.viseme_lookahead``."""
    return dataclasses.replace(net_spec("viseme", cfg, store), viseme_lookahead=cfg.net.viseme_lookahead)


class VisemeTrainer(Trainer):
    """Trains V on soft viseme targets."""

    kind = "viseme"
    default_best = ("frame_acc", "max")

    def __init__(self, cfg: TrainConfig, store: Any, run_dir: Any, env: Any = None) -> None:
        if not bool(store.takes.has_visemes[store.takes.in_split("train")].any()):
            raise FactsError(f"{store.path}: no training take has viseme labels; build the dataset "
                             "from aligned takes (facts align, then facts build-dataset)")
        super().__init__(cfg, store, run_dir, env)

    def build(self) -> None:
        self.nets["viseme"] = VisemeClassifier(viseme_spec(self.cfg, self.store)).to(self.device)
        self.opts["viseme"] = self.make_adam(self.nets["viseme"])
        self.weights = viseme_weight_vector(self.cfg.loss.viseme_weights, self.device)

    def _targets(self, visemes: torch.Tensor) -> torch.Tensor:
        """The training targets: the labels, label-smoothed by ``loss.viseme_smoothing``."""
        e = self.cfg.loss.viseme_smoothing
        return visemes if e == 0 else (1.0 - e) * visemes + e / visemes.shape[-1]

    def train_step(self, step: int) -> dict[str, torch.Tensor]:
        batch = self.sampler.sample()
        with self.autocast():
            logits, _ = self.fwd["viseme"](batch.controls)
        loss = soft_cross_entropy(logits, self._targets(batch.visemes), self.weights, batch.has_visemes)
        self.backward_and_step(loss, "viseme")
        return {"loss": loss.detach()}

    def validate(self) -> dict[str, float]:
        net = self.nets["viseme"].eval()
        tally = Tally()
        for batch in self.val_batches():
            if not bool(batch.has_visemes.any()):
                continue
            logits, _ = net(batch.controls)
            n = int(batch.has_visemes.sum()) * batch.controls.shape[1]
            tally.add_mean("loss", soft_cross_entropy(logits, batch.visemes, self.weights, batch.has_visemes), n)
            for key, (hits, count) in viseme_frame_stats(logits, batch.visemes, batch.has_visemes).items():
                tally.add(key, hits, count)
        return tally.means()
