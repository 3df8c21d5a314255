"""The fast training paths compute what the plain ones do, and the speed options do what they say.

- :class:`facts.train.layers.Dropout`: Bernoulli(1 - p) keep mask, ``1 / (1 - p)`` scaling,
  seeded by torch's generator, the plain layer in eval mode.
- :class:`facts.train.layers.LeakyReLU`: values, gradients and the critic's double-backward
  penalty gradients equal to ``nn.LeakyReLU``'s (native and unrolled GRU penalty paths).
- ``gan.gp_every``: the penalty runs on every k-th D step only, weighted by k.
- ``gan.gp_precision``: the penalty's critic in fp32 (the default, also under bf16 autocast)
  or under the step's bf16 autocast (``amp``).
- The trainers' CPU Adam is the fused one and updates as the per-tensor one does.
"""

from __future__ import annotations

import copy
import math
import os
from pathlib import Path

import pytest
import torch
from test_train_trainer import TINY, write_synthetic_store
from torch import nn

from facts.train import layers
from facts.train.config import ConfigError, load_config
from facts.train.losses import gradient_penalty
from facts.train.networks import Discriminator, Generator, NetSpec
from facts.train.train_stargan import StarGANTrainer
from facts.train.train_viseme import VisemeTrainer
from facts.train.trainer import Env

os.environ.setdefault("FACTS_NO_PROGRESS", "1")


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize("p", [0.1, 0.4, 0.9])
def test_dropout_keeps_each_element_with_probability_one_minus_p(p, dtype):
    torch.manual_seed(0)
    n = 400_000
    y = layers.Dropout(p).train()(torch.ones(n, dtype=dtype))
    assert y.dtype == dtype
    kept = y > 0
    sigma = math.sqrt(p * (1 - p) / n)
    assert abs(kept.float().mean().item() - (1 - p)) < 5 * sigma
    assert torch.equal(y[kept], torch.full_like(y[kept], 1.0 / (1.0 - p)))
    # Neighbours (the 32- or 16-bit parts of one random word) are independent.
    k = kept.float()
    for lag in (1, 2, 3):
        corr = torch.corrcoef(torch.stack([k[:-lag], k[lag:]]))[0, 1].item()
        assert abs(corr) < 5 / math.sqrt(n)


@pytest.mark.parametrize("bits", [16, 32])
def test_keep_mask_is_zero_or_the_scale_and_refuses_other_widths(bits):
    p = 0.4
    torch.manual_seed(0)
    mask = layers.keep_mask(torch.Size([1000]), p, bits=bits)
    assert mask.dtype == torch.float32
    assert set(mask.unique().tolist()) == {0.0, torch.tensor(1.0 / (1.0 - p)).item()}
    with pytest.raises(ValueError, match="16 or 32"):
        layers.keep_mask(torch.Size([4]), p, bits=8)


def test_dropout_is_seeded_and_plain_in_eval_mode():
    d = layers.Dropout(0.4).train()
    x = torch.randn(4, 30, 8)
    torch.manual_seed(3)
    a = d(x)
    torch.manual_seed(3)
    assert torch.equal(a, d(x))
    assert not torch.equal(a, d(x))
    assert torch.equal(d.eval()(x), x)
    assert torch.equal(layers.Dropout(0.0).train()(x), x)
    assert isinstance(d, nn.Dropout)


def test_dropout_gradient_is_the_mask():
    torch.manual_seed(1)
    x = torch.randn(6, 7, requires_grad=True)
    y = layers.Dropout(0.5).train()(x)
    y.sum().backward()
    torch.testing.assert_close(x.grad, (y.detach() != 0).float() * 2.0)


def _with_plain_layers(net: nn.Module) -> nn.Module:
    ref = copy.deepcopy(net)
    for m in list(ref.modules()):
        for name, child in list(m.named_children()):
            if isinstance(child, layers.LeakyReLU):
                setattr(m, name, nn.LeakyReLU(child.negative_slope))
    return ref


def _grads(net: nn.Module) -> dict[str, torch.Tensor]:
    # A parameter the penalty does not reach has no gradient here and a zero one in the plain path.
    return {n: (p.grad if p.grad is not None else torch.zeros_like(p)) for n, p in net.named_parameters()}


def test_leaky_relu_matches_plain_values_and_gradients():
    torch.manual_seed(0)
    x = torch.randn(5, 9, requires_grad=True)
    x2 = x.detach().clone().requires_grad_(True)
    y = layers.LeakyReLU(0.2).train()(x)
    y2 = nn.LeakyReLU(0.2)(x2)
    assert torch.equal(y, y2)
    g = torch.randn(5, 9)
    (y * g).sum().backward()
    (y2 * g).sum().backward()
    assert torch.equal(x.grad, x2.grad)


@pytest.mark.parametrize("mode", ["native", "unrolled"])
def test_penalty_gradients_match_the_plain_layers(mode):
    torch.manual_seed(0)
    d = Discriminator(NetSpec("discriminator", 12, (3,), hidden=32, dropout=0.0)).train()
    ref = _with_plain_layers(d)
    real, fake = torch.randn(4, 30, 12), torch.randn(4, 30, 12)
    for net in (d, ref):
        gen = torch.Generator()
        gen.manual_seed(1)
        net.zero_grad(set_to_none=True)
        critic, logits = net(torch.cat([real, fake]))
        loss = critic[4:].mean() - critic[:4].mean() + logits.square().mean()
        (loss + 10 * gradient_penalty(lambda z, net=net: net(z, mode)[0], real, fake, gen)).backward()
    a, b = _grads(d), _grads(ref)
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-7, msg=k)
    assert all(p.grad is not None for p in d.trunk.decoder.parameters())  # the D loss reaches them all


def test_penalty_skips_the_zero_branch():
    torch.manual_seed(0)
    d = Discriminator(NetSpec("discriminator", 12, (3,), hidden=16, dropout=0.0)).train()
    gradient_penalty(lambda z: d(z)[0], torch.randn(2, 5, 12), torch.randn(2, 5, 12)).backward()
    # The decoder's biases only enter through the activation masks: no gradient at all here.
    assert all(blk.fc1.bias.grad is None and blk.fc2.bias.grad is None for blk in d.trunk.decoder)
    ref = _with_plain_layers(Discriminator(NetSpec("discriminator", 12, (3,), hidden=16, dropout=0.0)))
    gradient_penalty(lambda z: ref(z)[0], torch.randn(2, 5, 12), torch.randn(2, 5, 12)).backward()
    assert all(torch.count_nonzero(blk.fc1.bias.grad) == 0 for blk in ref.trunk.decoder)


def test_networks_keep_their_state_dict_and_export_layers():
    g = Generator(NetSpec("generator", 6, (2,), hidden=8))
    names = set(g.state_dict())
    assert "trunk.encoder.0.fc1.weight" in names and not any("drop" in n or "act" in n for n in names)
    g.eval()
    x = torch.randn(2, 5, 6)
    with torch.no_grad():
        y, _ = g(x, torch.eye(2))
    assert y.shape == x.shape


def test_gp_every_must_be_positive():
    with pytest.raises(ConfigError, match="gan.gp_every"):
        load_config(None, ["gan.gp_every=0"])
    assert load_config(None, []).gan.gp_every == 1


@pytest.fixture(scope="module")
def small_store(tmp_path_factory):
    from facts.datasets.store import open_dataset

    return open_dataset(write_synthetic_store(tmp_path_factory.mktemp("speed") / "ds"))


def test_gp_every_runs_the_penalty_every_kth_step_weighted_by_k(small_store, tmp_path, monkeypatch):
    torch.set_num_threads(1)
    VisemeTrainer(load_config(None, TINY + ["steps=2"]), small_store, tmp_path / "v", Env(torch.device("cpu"))).fit()
    calls: list[float] = []
    import facts.train.train_stargan as ts

    real_gp = ts.gradient_penalty

    def counting(*a, **k):
        out = real_gp(*a, **k)
        calls.append(float(out.detach()))
        return out

    monkeypatch.setattr(ts, "gradient_penalty", counting)
    weights = []
    real_loss = ts.discriminator_loss

    def spy(*a, **k):
        weights.append(a[-1].gp)
        return real_loss(*a, **k)

    monkeypatch.setattr(ts, "discriminator_loss", spy)
    cfg = load_config(None, TINY + [f"viseme_checkpoint={Path(tmp_path / 'v' / 'final.safetensors')}",
                                    "gan.n_critic=2", "gan.gp_every=3", "loss.lambda_gp=10", "precision=fp32"])
    trainer = StarGANTrainer(cfg, small_store, tmp_path / "g", Env(torch.device("cpu")))
    metrics = [trainer.train_step(s) for s in range(7)]
    assert len(calls) == 3  # steps 0, 3 and 6
    assert weights == [30.0] * 7
    assert [float(m["d_gp"]) for m in metrics] == [calls[0]] * 3 + [calls[1]] * 3 + [calls[2]]


def _bf16_trainer(store, tmp_path, *keys):
    VisemeTrainer(load_config(None, TINY + ["steps=2"]), store, tmp_path / "v", Env(torch.device("cpu"))).fit()
    cfg = load_config(None, TINY + [f"viseme_checkpoint={Path(tmp_path / 'v' / 'final.safetensors')}",
                                    "precision=bf16", *keys])
    return StarGANTrainer(cfg, store, tmp_path / "g", Env(torch.device("cpu"), amp=True))


def test_gp_precision_amp_runs_the_penalty_critic_in_bf16(small_store, tmp_path):
    torch.manual_seed(0)
    trainer = _bf16_trainer(small_store, tmp_path, "gan.gp_precision=amp", "net.dropout=0")
    d = trainer.nets["discriminator"]
    seen = []
    d.critic.register_forward_pre_hook(lambda _, args: seen.append(args[0].dtype))
    x = next(iter(trainer.val_batches())).controls
    score = trainer.penalty_critic(x)
    assert seen == [torch.bfloat16] and score.dtype == torch.float32
    trainer.cfg.gan.gp_precision = "fp32"
    with trainer.autocast():
        exact = trainer.penalty_critic(x)
    assert seen[-1] == torch.float32
    torch.testing.assert_close(exact, d(x, "native")[0], rtol=0, atol=0)  # autocast off inside
    assert (score - exact).abs().max() < 0.05 * exact.abs().max() + 1e-3
    for s in range(3):
        assert all(torch.isfinite(v).all() for v in trainer.train_step(s).values())


def test_cpu_adam_is_fused_and_updates_like_the_plain_one(small_store, tmp_path):
    trainer = _bf16_trainer(small_store, tmp_path)
    assert all(o.param_groups[0]["fused"] for o in trainer.opts.values())
    torch.manual_seed(0)
    nets = [nn.Linear(7, 5), nn.Linear(7, 5)]
    nets[1].load_state_dict(nets[0].state_dict())
    opts = [trainer.make_adam(nets[0]), torch.optim.Adam(nets[1].parameters(), **{
        k: trainer.opts["generator"].param_groups[0][k] for k in ("lr", "betas", "weight_decay")})]
    for _ in range(5):
        x = torch.randn(3, 7)
        for net, opt in zip(nets, opts):
            opt.zero_grad()
            net(x).square().sum().backward()
            opt.step()
    for a, b in zip(nets[0].parameters(), nets[1].parameters()):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-7)
