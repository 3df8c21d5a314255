"""Generator options of the recipe, each off by default (the paper's network).

``net.style_combos``: G's output shift and gain per combination of style labels. Started from
the training split's moments per combination and with the source recognised, the generator
without its trunk is per-control moment matching between the two styles' moments; the option
changes the network, exports, and the default leaves the per-label network as it was.
``net.zero_out``: G's output layer starts at zero, so G starts as its skip connection.
``net.source_detach``: G's other terms no longer reach its source-style recognition through
the output path; the forward pass is unchanged. ``gan.freeze_style_path``: the shift and gain
stay at the moments they start from while the rest of G trains.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from test_train_trainer import CPU, TINY, single_thread, write_synthetic_store

from facts.datasets.store import open_dataset
from facts.train.config import TrainConfig, load_config
from facts.train.networks import Generator, GeneratorOptions, NetSpec, combination_code, n_combinations
from facts.train.train_stargan import StarGANTrainer, combination_statistics

N, AXES = 7, (3, 2)


def _code(b: int, labels: tuple[int, int]) -> torch.Tensor:
    code = torch.zeros(b, 5)
    code[:, labels[0]] = 1
    code[:, 3 + labels[1]] = 1
    return code


def _spec(**options) -> NetSpec:
    return NetSpec(kind="generator", n_controls=N, axis_sizes=AXES, hidden=16, enc_blocks=1, dec_blocks=1,
                   generator=GeneratorOptions(style_to_output=True, style_scale=True, **options))


def test_combination_code_is_the_outer_product():
    a, b = torch.tensor([[0.0, 1.0, 0.0]]), torch.tensor([[0.25, 0.75]])
    code = combination_code([a, b])
    assert n_combinations(AXES) == 6 and code.shape == (1, 6)
    torch.testing.assert_close(code, torch.tensor([[0.0, 0.0, 0.25, 0.75, 0.0, 0.0]]))
    assert combination_code([a]) is a


def test_default_keeps_the_per_label_network():
    assert TrainConfig().net.style_combos is False
    torch.manual_seed(0)
    per_label = Generator(_spec())
    torch.manual_seed(0)
    same = Generator(_spec(style_combos=False))
    assert per_label.style_shift.weight.shape == (N, 5)
    for p, q in zip(per_label.state_dict().values(), same.state_dict().values(), strict=True):
        assert torch.equal(p, q)
    assert Generator(_spec(style_combos=True)).style_shift.weight.shape == (N, 6)


def _path_only(g: Generator, src: tuple[int, int], means: torch.Tensor, log_sds: torch.Tensor) -> None:
    """No trunk, the shift and gain given, and the source recognised as ``src`` on every frame."""
    with torch.no_grad():
        g.out.weight.zero_()
        g.out.bias.zero_()
        g.style_shift.weight.copy_(means.T)
        g.style_log_gain.weight.copy_(log_sds.T)
        g.recognise.weight.zero_()
        g.recognise.bias.copy_(_code(1, src)[0] * 50.0)


def test_combos_are_moment_matching_between_combinations():
    g = Generator(_spec(style_combos=True)).eval()
    src, tgt = (0, 1), (2, 0)
    means, log_sds = torch.randn(6, N), 0.3 * torch.randn(6, N)
    _path_only(g, src, means, log_sds)
    x = torch.randn(2, 9, N)
    with torch.no_grad():
        y, _ = g(x, _code(2, tgt))
        y2, _ = g(x, _code(2, (2, 1)))
    ks, kt = src[0] * 2 + src[1], tgt[0] * 2 + tgt[1]
    ratio = torch.exp((log_sds[kt] - log_sds[ks]).clamp(-1.0, 1.0))
    torch.testing.assert_close(y, means[kt] + ratio * (x - means[ks]), atol=1e-4, rtol=1e-4)
    # Another target combination on the same axis gives another output: the combination matters.
    assert float((y2 - y).abs().max()) > 1e-2


def test_trainer_starts_combos_at_the_combination_moments(tmp_path):
    store = open_dataset(write_synthetic_store(tmp_path / "ds"))
    means, log_sds = combination_statistics(store)
    sizes = tuple(len(labels) for _, labels in store.style_axes)
    assert means.shape == log_sds.shape == (n_combinations(sizes), len(store.control_names))
    assert bool(torch.isfinite(means).all()) and bool(torch.isfinite(log_sds).all())
    cfg = load_config(None, TINY + ["steps=2", "val.every=2", "ckpt.every=2", "loss.mouth=none",
                                    "net.style_to_output=true", "net.style_scale=true", "net.style_combos=true",
                                    "gan.shift_init=data", "net.zero_out=true"])
    with single_thread():
        trainer = StarGANTrainer(cfg, store, tmp_path / "g", CPU)
        torch.testing.assert_close(trainer.nets["generator"].style_shift.weight, means.T)
        torch.testing.assert_close(trainer.nets["generator"].style_log_gain.weight, log_sds.T)
        assert not trainer.nets["generator"].out.weight.any()
        trainer.fit()
    assert Path(tmp_path / "g" / "final.safetensors").is_file()


def test_freeze_style_path_keeps_the_moments_while_the_trunk_trains(tmp_path):
    assert TrainConfig().gan.freeze_style_path is False
    store = open_dataset(write_synthetic_store(tmp_path / "ds"))
    means, log_sds = combination_statistics(store)
    base = TINY + ["steps=4", "val.every=4", "ckpt.every=4", "loss.mouth=none", "gan.n_critic=1",
                   "net.style_to_output=true", "net.style_scale=true", "net.style_combos=true",
                   "gan.shift_init=data", "net.source_detach=true"]
    moved = {}
    for freeze in (False, True):
        cfg = load_config(None, base + [f"gan.freeze_style_path={str(freeze).lower()}"])
        with single_thread():
            trainer = StarGANTrainer(cfg, store, tmp_path / f"g{freeze}", CPU)
            trunk0 = trainer.nets["generator"].trunk.inp[0].weight.detach().clone()
            trainer.fit()
        g = trainer.nets["generator"]
        moved[freeze] = float((g.style_shift.weight.detach() - means.T).abs().max())
        assert float((g.trunk.inp[0].weight.detach() - trunk0).abs().max()) > 0.0
        if freeze:
            torch.testing.assert_close(g.style_log_gain.weight, log_sds.T)
    assert moved[True] == 0.0 and moved[False] > 0.0


def test_combos_generator_exports_to_onnx(tmp_path):
    from facts.devkit.tiny_models import style_generator_checkpoint
    from facts.export.onnx_export import export_onnx

    ckpt = style_generator_checkpoint(tmp_path / "g.safetensors", style_scale=True, style_combos=True)
    result = export_onnx(ckpt, tmp_path / "g.onnx",
                         streaming=True)
    assert Path(result.path).is_file()


@pytest.mark.parametrize("flag", ["true", "false"])
def test_config_keys_parse(flag):
    keys = ("style_combos", "zero_out", "source_detach")
    net = load_config(None, [f"net.{k}={flag}" for k in keys]).net
    assert net.style_combos is net.zero_out is net.source_detach is (flag == "true")


@pytest.mark.parametrize("combos", [False, True])
def test_source_detach_keeps_the_output_and_cuts_the_recognition_gradient(combos):
    assert TrainConfig().net.source_detach is False
    x, code = torch.randn(2, 9, N), _code(2, (2, 1))
    nets = {}
    for detach in (False, True):
        torch.manual_seed(0)
        g = Generator(_spec(style_combos=combos, source_detach=detach))
        with torch.no_grad():
            g.style_shift.weight.normal_(0.0, 0.5)
        y, _, logits = g.forward_with_source(x, code)
        y.square().sum().backward()
        nets[detach] = (y.detach(), logits.detach(), g.recognise.weight.grad)
    torch.testing.assert_close(nets[True][0], nets[False][0])
    torch.testing.assert_close(nets[True][1], nets[False][1])
    # Through the output the recognition head gets a gradient only without the detach.
    assert float(nets[False][2].abs().max()) > 1e-4
    assert nets[True][2] is None or not nets[True][2].any()


def test_zero_out_starts_the_paper_generator_as_the_identity():
    assert TrainConfig().net.zero_out is False
    paper = NetSpec(kind="generator", n_controls=N, axis_sizes=AXES, hidden=16, enc_blocks=1, dec_blocks=1)
    x, code = torch.randn(2, 9, N), _code(2, (1, 0))
    torch.manual_seed(0)
    plain = Generator(paper).eval()
    torch.manual_seed(0)
    zeroed = Generator(dataclasses.replace(paper, generator=GeneratorOptions(zero_out=True))).eval()
    with torch.no_grad():
        assert float((plain(x, code)[0] - x).abs().max()) > 1e-3
        torch.testing.assert_close(zeroed(x, code)[0], x)
    # Only the output layer differs from the default initialisation.
    for (name, p), q in zip(plain.state_dict().items(), zeroed.state_dict().values(), strict=True):
        assert torch.equal(p, q) != name.startswith("out."), name
