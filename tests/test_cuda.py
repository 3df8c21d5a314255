"""The CUDA training paths (skipped without a CUDA device; ``bench/gpu/gpu_check.sh`` runs them).

- The critic's penalty with the ``unrolled`` and ``cudnn_off`` GRU kernels on CUDA gives the
  CPU kernel's gradients (the penalty differentiates twice, which cuDNN's RNN cannot).
- The fast layers fall back to ``torch.nn`` on CUDA and keep their gradients.
- A StarGAN trains a few steps on CUDA with bf16 autocast (``precision=auto``) to finite losses,
  also with the penalty under autocast (``gan.gp_precision=amp``, the unrolled GRU in bf16).
"""

from __future__ import annotations

import math
import os

import pytest
import torch
from test_train_trainer import TINY, write_synthetic_store

from facts.train import layers
from facts.train.config import load_config
from facts.train.losses import gradient_penalty
from facts.train.networks import Discriminator, NetSpec
from facts.train.train_stargan import StarGANTrainer
from facts.train.train_viseme import VisemeTrainer
from facts.train.trainer import Env

os.environ.setdefault("FACTS_NO_PROGRESS", "1")
pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
CUDA = torch.device("cuda")


def _penalty_grads(d: Discriminator, mode: str, device: torch.device) -> dict[str, torch.Tensor]:
    """Penalty gradients at fixed windows (real == fake, so the random interpolation weight drops out)."""
    d = d.to(device)
    d.zero_grad(set_to_none=True)
    x = torch.linspace(-2, 2, 6 * 30 * 12).reshape(6, 30, 12).sin().to(device)
    gradient_penalty(lambda z: d(z, mode)[0], x, x).backward()
    return {n: (p.grad if p.grad is not None else torch.zeros_like(p)).cpu() for n, p in d.named_parameters()}


@pytest.mark.parametrize("mode", ["unrolled", "cudnn_off"])
def test_cuda_penalty_matches_cpu_kernel(mode):
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.manual_seed(0)
    d = Discriminator(NetSpec("discriminator", 12, (3,), hidden=64, dropout=0.0)).train()
    ref = _penalty_grads(d, "native", torch.device("cpu"))
    got = _penalty_grads(d, mode, CUDA)
    assert ref.keys() == got.keys()
    for k in ref:
        torch.testing.assert_close(got[k], ref[k], rtol=1e-3, atol=1e-5, msg=k)


def test_fast_layers_on_cuda():
    torch.manual_seed(0)
    x = torch.randn(400_000, device=CUDA, requires_grad=True)
    y = layers.Dropout(0.4).train()(x)
    kept = (y != 0).float().mean().item()
    assert abs(kept - 0.6) < 0.005
    z = layers.LeakyReLU(0.2).train()(x)
    z.sum().backward()
    torch.testing.assert_close(x.grad, torch.where(x > 0, 1.0, 0.2).to(x.dtype))


def _cuda_stargan(tmp_path, keys: list[str]) -> StarGANTrainer:
    """A StarGAN trainer on CUDA with bf16 autocast (``keys`` added), its V trained there first."""
    from facts.datasets.store import open_dataset

    store = open_dataset(write_synthetic_store(tmp_path / "ds"))
    env = Env(device=CUDA, amp=True)
    VisemeTrainer(load_config(None, TINY + ["steps=3", "device=cuda"]), store, tmp_path / "v", env).fit()
    cfg = load_config(None, TINY + ["device=cuda", "gan.n_critic=2", *keys,
                                    f"viseme_checkpoint={tmp_path / 'v' / 'final.safetensors'}"])
    return StarGANTrainer(cfg, store, tmp_path / "g", env)


def test_stargan_trains_on_cuda_with_bf16_autocast(tmp_path):
    trainer = _cuda_stargan(tmp_path, ["steps=6", "gan.gp_every=2"])
    assert trainer.gp_mode == "unrolled"
    metrics = [trainer.train_step(s) for s in range(4)]
    for m in metrics:
        for k, v in m.items():
            assert torch.isfinite(v).all(), k
    val = trainer.validate()
    assert val and all(math.isfinite(v) for v in val.values())


def test_stargan_bf16_penalty_on_cuda(tmp_path):
    trainer = _cuda_stargan(tmp_path, ["steps=4", "gan.gp_precision=amp"])
    x = next(iter(trainer.val_batches())).controls
    assert trainer.penalty_critic(x).dtype == torch.float32
    for s in range(4):
        for k, v in trainer.train_step(s).items():
            assert torch.isfinite(v).all(), k
