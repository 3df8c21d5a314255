"""``facts train viseme``: the viseme classifier V (paper Section 2.2.1).

V learns per-frame viseme probabilities from animation alone, on every style, so that it
measures mouth shape independently of emotion and speaker. The loss is the soft-target
cross-entropy against the dataset's audio-derived viseme probabilities, on windows whose take
has them (optional per-viseme weights, e.g. ``loss.viseme_weights = {p = 3.0}``). Validation
reports the frame accuracy, the bilabial recall and the loss; ``best.safetensors`` follows
the frame accuracy.

Style robustness (``aug.*``, off by default as in the paper): the mouth term asks V to give
G(x, s') the visemes of x, so a V that reads a style's cues as visemes penalises the style
itself. ``aug.style_shift`` adds to a window the difference between another style's mean
controls and its own (training-split means, so V sees every viseme under every style's
offsets) and ``aug.gain`` scales each control about the window's mean by a random factor
(styles that exaggerate or damp articulation). See :func:`style_means`. ``aug.moment_match``
maps a window from its style to a random other one with the training split's per-control
moments (:func:`style_moments`; the moment-matching baseline used as a style transfer), the
viseme labels unchanged. ``aug.smooth`` low-passes a window along time by a random number of
passes of a zero-phase 3-tap filter (:func:`smooth_passes`; styles with smoothed or lagged
transitions).

Other options against style cues: ``net.viseme_other_gain`` scales the controls outside the
rig's mouth group (0: V reads only lips, jaw and tongue), stored in V's spec (``input_gain``)
so the viseme term, evaluation and export read the same; ``net.viseme_lookahead`` lets V's
output at frame t read a few frames ahead (styles that move the lips a little later or earlier
than the audio); ``loss.viseme_smoothing`` smooths the targets.

Raises :class:`~facts.toolkit.errors.FactsError` when the dataset has no viseme labels.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch

from facts.phonemes.visemes import N_VISEMES, VISEMES
from facts.toolkit.errors import FactsError
from facts.toolkit.rigs import mouth_indices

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


def style_moments(store: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mean and standard deviation of the normalised controls per style combination of the
    training split: ``(means [K, N], sds [K, N], combos [K, A])`` with the label indices of each
    combination."""
    takes = store.takes
    sums: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray, int]] = {}
    n_controls = len(store.control_names)
    for r in takes.in_split("train"):
        lo, n = int(takes.offset[r]), int(takes.length[r])
        key = tuple(int(v) for v in takes.styles[r])
        x = np.asarray(store.frames[lo : lo + n], np.float64)
        s, s2, c = sums.get(key, (np.zeros(n_controls), np.zeros(n_controls), 0))
        sums[key] = (s + x.sum(0), s2 + (x * x).sum(0), c + n)
    keys = sorted(sums)
    raw = np.stack([sums[k][0] / sums[k][2] for k in keys])
    raw_sd = np.sqrt(np.maximum(np.stack([sums[k][1] / sums[k][2] for k in keys]) - raw * raw, 0.0))
    std = np.asarray(store.std, np.float64)
    means = (raw - np.asarray(store.mean, np.float64)) / std
    return (torch.as_tensor(means, dtype=torch.float32), torch.as_tensor(raw_sd / std, dtype=torch.float32),
            torch.as_tensor(keys, dtype=torch.long))


def style_means(store: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean normalised controls per style combination of the training split: ``(means [K, N],
    combos [K, A])`` with the label indices of each combination."""
    means, _, combos = style_moments(store)
    return means, combos


def smooth_passes(x: torch.Tensor, passes: torch.Tensor) -> torch.Tensor:
    """``x [B, T, N]`` with ``passes[b]`` passes of the zero-phase ``[1, 2, 1] / 4`` filter along
    time applied to window ``b`` (its first and last frames repeated past the ends)."""
    out = x
    for k in range(int(passes.max()) if passes.numel() else 0):
        padded = torch.cat([out[:, :1], out, out[:, -1:]], dim=1)
        smoothed = 0.25 * padded[:, :-2] + 0.5 * padded[:, 1:-1] + 0.25 * padded[:, 2:]
        out = torch.where((passes > k)[:, None, None], smoothed, out)
    return out


def viseme_spec(cfg: TrainConfig, store: Any) -> NetSpec:
    """V's :class:`NetSpec`, carrying the per-control input gain (``net.viseme_other_gain != 1``)
    and the lookahead (``net.viseme_lookahead > 0``) when they are set."""
    spec = net_spec("viseme", cfg, store)
    extra = dict(spec.extra)
    other = float(cfg.net.viseme_other_gain)
    if other != 1.0:
        mouth = set(mouth_indices(str(store.rig), store.control_names))
        extra["input_gain"] = [1.0 if i in mouth else other for i in range(len(store.control_names))]
    if cfg.net.viseme_lookahead > 0:
        extra["lookahead"] = int(cfg.net.viseme_lookahead)
    return dataclasses.replace(spec, extra=extra)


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
        aug = self.cfg.aug
        on = aug.style_shift > 0 or aug.gain > 0 or aug.moment_match > 0 or aug.smooth > 0
        self.aug_gen = self.make_generator("augment", 3) if on else None
        if aug.style_shift > 0 or aug.moment_match > 0:
            means, sds, combos = style_moments(self.store)
            self.style_mean, self.style_combo = means.to(self.device), combos.to(self.device)
            # A control (nearly) constant in a style is shifted, not scaled, as in the moment-matching baseline.
            self.style_sd = sds.clamp_min(1e-3).to(self.device)

    def _augment(self, x: torch.Tensor, styles: torch.Tensor) -> torch.Tensor:
        """``x [B, T, N]`` under the configured style augmentation (see the module doc)."""
        aug, gen, b = self.cfg.aug, self.aug_gen, x.shape[0]
        dev = x.device
        if aug.gain > 0:
            g = 1.0 + aug.gain * (2.0 * torch.rand(b, 1, x.shape[2], device=dev, generator=gen) - 1.0)
            centre = x.mean(dim=1, keepdim=True)
            x = centre + (x - centre) * g
        if aug.style_shift > 0 or aug.moment_match > 0:
            own = (styles[:, None, :] == self.style_combo[None]).all(-1)  # [B, K]
            has_own = own.any(-1)
            own_idx = own.float().argmax(-1)
        if aug.style_shift > 0:
            other = torch.randint(len(self.style_combo), (b,), device=dev, generator=gen)
            use = (torch.rand(b, device=dev, generator=gen) < aug.style_shift) & has_own
            shift = self.style_mean[other] - self.style_mean[own_idx]
            x = x + torch.where(use[:, None], shift, torch.zeros_like(shift))[:, None, :]
        if aug.moment_match > 0:
            other = torch.randint(len(self.style_combo), (b,), device=dev, generator=gen)
            use = (torch.rand(b, device=dev, generator=gen) < aug.moment_match) & has_own
            scale = self.style_sd[other] / self.style_sd[own_idx]
            mapped = (x - self.style_mean[own_idx][:, None]) * scale[:, None] + self.style_mean[other][:, None]
            x = torch.where(use[:, None, None], mapped, x)
        if aug.smooth > 0:
            x = smooth_passes(x, torch.randint(aug.smooth + 1, (b,), device=dev, generator=gen))
        return x

    def _targets(self, visemes: torch.Tensor) -> torch.Tensor:
        """The training targets: the labels, label-smoothed by ``loss.viseme_smoothing``."""
        e = self.cfg.loss.viseme_smoothing
        return visemes if e == 0 else (1.0 - e) * visemes + e / visemes.shape[-1]

    def train_step(self, step: int) -> dict[str, torch.Tensor]:
        batch = self.sampler.sample()
        x = self._augment(batch.controls, batch.styles) if self.aug_gen is not None else batch.controls
        with self.autocast():
            logits, _ = self.fwd["viseme"](x)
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
