"""``facts train style-classifier``: the style classifier E that measures transfer.

E has D's shape without the critic and is trained only on real windows to recognise each
style axis (cross-entropy per axis, averaged). It never trains the generator; the StarGAN's
validation runs it on transferred windows (``style_checkpoint=``) to measure how often the
target style is recognised. Validation reports the accuracy per axis and their mean
(``acc``, which ``best.safetensors`` follows).
"""

from __future__ import annotations

import torch

from .losses import style_accuracy, style_cross_entropy
from .networks import StyleClassifier
from .trainer import Trainer, net_spec
from .validation import Tally


class StyleTrainer(Trainer):
    """Trains E on the real data's style labels."""

    kind = "style"
    default_best = ("acc", "max")

    def build(self) -> None:
        self.nets["style"] = StyleClassifier(net_spec("style", self.cfg, self.store)).to(self.device)
        self.opts["style"] = self.make_adam(self.nets["style"])

    def train_step(self, step: int) -> dict[str, torch.Tensor]:
        batch = self.sampler.sample()
        with self.autocast():
            logits = self.fwd["style"](batch.controls)
        loss = style_cross_entropy(logits, batch.styles, self.axis_sizes)
        self.backward_and_step(loss, "style")
        return {"loss": loss.detach()}

    def validate(self) -> dict[str, float]:
        net = self.nets["style"].eval()
        tally = Tally()
        for batch in self.val_batches():
            logits = net(batch.controls)
            b = batch.controls.shape[0]
            tally.add_mean("loss", style_cross_entropy(logits, batch.styles, self.axis_sizes), b)
            acc = style_accuracy(logits, batch.styles, self.axis_sizes)
            for (name, _), a in zip(self.axes, acc):
                tally.add_mean(f"acc_{name}", a, b)
            tally.add_mean("acc", acc.mean(), b)
        return tally.means()
