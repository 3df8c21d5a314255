"""The recipe's departures from the paper: each a config key whose default is the paper's value.

The style-to-output generator (per-label shift with G's own source recognition), the identity
term, the training diagnostics, and the shipped TOML recipes.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch
from test_train_trainer import CPU, TINY, single_thread, write_synthetic_store

import facts
from facts.datasets.store import open_dataset
from facts.render.plots import read_training_log
from facts.train.config import REMOVED_KEYS, TrainConfig, load_config
from facts.train.losses import gradient_norms_at, identity_loss, source_style_loss
from facts.train.networks import Generator, GeneratorOptions, NetSpec, split_axes
from facts.train.train_stargan import StarGANTrainer, label_statistics

N, AXES = 7, (3, 2)
RECIPES = Path(facts.__file__).resolve().parent / "recipes"


def _spec(style_to_output: bool) -> NetSpec:
    return NetSpec(kind="generator", n_controls=N, axis_sizes=AXES, hidden=16, enc_blocks=1, dec_blocks=1,
                   generator=GeneratorOptions(style_to_output=style_to_output))


def _code(b: int, labels: tuple[int, int]) -> torch.Tensor:
    code = torch.zeros(b, 5)
    code[:, labels[0]] = 1
    code[:, 3 + labels[1]] = 1
    return code


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return open_dataset(write_synthetic_store(tmp_path_factory.mktemp("ds") / "ds"))


def test_paper_defaults_stay_available():
    cfg = TrainConfig()
    assert cfg.net.style_to_output is False and cfg.gan.shift_init == "zero"
    assert cfg.loss.lambda_id == 0.0
    with pytest.raises(facts.toolkit.errors.FactsError, match="gan.shift_init"):
        load_config(None, ["gan.shift_init=mean"])


@pytest.mark.parametrize("name", ["viseme.toml", "style.toml", "stargan.toml", "stargan-paper.toml",
                                  "real-takes.toml"])
def test_shipped_recipes_load(name):
    cfg = load_config(RECIPES / name)
    assert cfg.steps > 0
    if name == "stargan-paper.toml":
        assert (cfg.optim.lr, cfg.gan.n_critic, cfg.loss.lambda_cyc, cfg.loss.lambda_cls) == (1e-4, 5, 10.0, 1.0)
        assert not cfg.net.style_to_output
        assert not (cfg.net.style_combos or cfg.net.zero_out or cfg.net.source_detach or cfg.gan.freeze_style_path)
        assert cfg.loss.lambda_id == 0.0 and cfg.net.viseme_path == ""
    if name == "stargan.toml":
        assert cfg.net.style_to_output and cfg.loss.mouth == "viseme"
        assert cfg.net.style_combos and cfg.net.zero_out and cfg.net.source_detach and cfg.gan.freeze_style_path
        assert (cfg.loss.lambda_id, cfg.loss.lambda_src, cfg.gan.shift_init) == (100.0, 10.0, "data")
        assert cfg.net.viseme_path == "mouth" and cfg.net.viseme_context == 4
    if name == "real-takes.toml":
        assert cfg.net.base == "moments" and cfg.net.still_only and cfg.net.keep_closures
        assert cfg.net.still_only_group == "mouth"  # the speech keeps the statistic; the rest may move
        # closed lips kept by one share for the take, on the speech controls only
        assert (cfg.net.closure_quantile, cfg.net.closure_group) == (0.9, "speech")
        assert cfg.loss.mouth == "none" and cfg.loss.lambda_cyc == 0.0
        assert cfg.net.keep_jitter and cfg.net.jitter_scope == "take"  # the take's jitter, each control's share G's
        assert cfg.net.speech_from_take  # the speech from the take's own level, so a quiet take keeps speaking


def test_no_recipe_names_a_removed_key():
    recipes = sorted(RECIPES.glob("*.toml"))
    assert [p.name for p in recipes] == ["real-emotion.toml", "real-takes.toml", "stargan-paper.toml",
                                         "stargan.toml", "style.toml", "viseme.toml"]
    for path in recipes:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
        keys = {f"{k}.{kk}" for k, v in data.items() if isinstance(v, dict) for kk in v} | set(data)
        assert not keys & set(REMOVED_KEYS), path.name
        assert load_config(path).steps > 0


def test_style_to_output_starts_as_the_paper_network():
    torch.manual_seed(0)
    paper = Generator(_spec(False)).eval()
    torch.manual_seed(0)
    ours = Generator(_spec(True)).eval()
    x, code = torch.randn(2, 11, N), _code(2, (1, 0))
    torch.testing.assert_close(ours(x, code)[0], paper(x, code)[0])


def test_style_to_output_adds_the_label_shift_minus_the_recognised_source():
    g = Generator(_spec(True)).eval()
    shift = torch.randn(N, 5)
    with torch.no_grad():
        g.out.weight.zero_()
        g.out.bias.zero_()
        g.style_shift.weight.copy_(shift)
    x, code = torch.randn(2, 9, N), _code(2, (2, 1))
    y, _, logits = g.forward_with_source(x, code)
    q = torch.cat([torch.softmax(p, -1) for p in split_axes(logits, AXES)], -1)
    torch.testing.assert_close(y - x, (code[:, None, :] - q) @ shift.T)
    # When the head recognises the target as the source, nothing is added.
    with torch.no_grad():
        g.recognise.weight.zero_()
        g.recognise.bias.copy_(code[0] * 50.0)
    y_same, _ = g(x, code)
    torch.testing.assert_close(y_same, x, atol=1e-4, rtol=0)


def test_style_scale_is_moment_matching_when_the_source_is_recognised():
    spec = NetSpec(kind="generator", n_controls=N, axis_sizes=AXES, hidden=16, enc_blocks=1, dec_blocks=1,
                   generator=GeneratorOptions(style_to_output=True, style_scale=True))
    g = Generator(spec).eval()
    src, tgt = _code(2, (0, 1)), _code(2, (2, 1))
    shift, log_gain = torch.randn(N, 5), 0.3 * torch.randn(N, 5)
    with torch.no_grad():
        g.out.weight.zero_()
        g.out.bias.zero_()
        g.style_shift.weight.copy_(shift)
        g.style_log_gain.weight.copy_(log_gain)
        g.recognise.weight.zero_()
        g.recognise.bias.copy_(src[0] * 50.0)
    x = torch.randn(2, 9, N)
    y, _ = g(x, tgt)
    mu_s, mu_t = src @ shift.T, tgt @ shift.T
    ratio = torch.exp(((tgt - src) @ log_gain.T).clamp(-1.0, 1.0))
    torch.testing.assert_close(y, mu_t[:, None] + ratio[:, None] * (x - mu_s[:, None]), atol=1e-4, rtol=1e-4)


def test_style_to_output_streams_like_one_pass():
    g = Generator(_spec(True)).eval()
    with torch.no_grad():
        g.style_shift.weight.normal_()
    x, code = torch.randn(2, 40, N), _code(2, (0, 1))
    whole, _ = g(x, code)
    first, h = g(x[:, :13], code)
    second, _ = g(x[:, 13:], code, h)
    torch.testing.assert_close(torch.cat([first, second], 1), whole, atol=1e-5, rtol=1e-5)


def test_new_loss_terms():
    x = torch.zeros(2, 4, 3)
    assert float(identity_loss(x, x + 0.5)) == pytest.approx(0.5)
    logits = torch.zeros(2, 4, 5)
    logits[..., 1] = logits[..., 3] = 20.0
    styles = torch.tensor([[1, 0], [1, 0]])
    assert float(source_style_loss(logits, styles, (3, 2))) < 1e-6
    out = torch.randn(2, 3, requires_grad=True)
    norms = gradient_norms_at({"a": (3 * out).sum(), "b": torch.zeros(())}, out)
    assert float(norms["a"]) == pytest.approx(3 * 6 ** 0.5, rel=1e-5) and float(norms["b"]) == 0.0


def test_label_statistics_are_centred_per_axis(store):
    sizes = [len(labels) for _, labels in store.style_axes]
    shifts, log_gains = label_statistics(store)
    assert shifts.shape == log_gains.shape == (sum(sizes), len(store.control_names))
    for part in torch.split(shifts, sizes):
        torch.testing.assert_close(part.sum(0), torch.zeros(shifts.shape[1]), atol=1e-5, rtol=0)
    assert float(shifts.abs().max()) > 0.1  # the synthetic styles differ in their means
    assert float(log_gains.abs().max()) <= 0.5


def test_recipe_departures_train_and_log_diagnostics(store, tmp_path):
    run = tmp_path / "g"
    cfg = load_config(None, TINY + ["steps=8", "val.every=8", "ckpt.every=8", "gan.n_critic=2", "loss.mouth=none",
                                    "net.style_to_output=true", "net.style_scale=true", "gan.shift_init=data",
                                    "loss.lambda_id=1", "gan.diagnostics=true", "log.every=2"])
    with single_thread():
        trainer = StarGANTrainer(cfg, store, run, CPU)
        shifts, log_gains = label_statistics(store)
        torch.testing.assert_close(trainer.nets["generator"].style_shift.weight, shifts.T)
        torch.testing.assert_close(trainer.nets["generator"].style_log_gain.weight, log_gains.T)
        trainer.fit()
    train = [r for r in read_training_log(run / "metrics.jsonl") if r["phase"] == "train"]
    for key in ("d_acc_real", "d_acc_fake", "g_src", "g_id", "gn_adv", "gn_cls", "gn_cyc", "gn_id"):
        assert np.isfinite(train[-1][key]), key
    assert train[-1]["gn_cyc"] > 0
    assert "gn_src" not in train[-1]  # the source term does not act on G's output


def test_style_to_output_generator_exports_to_onnx_with_parity(tmp_path):
    from facts.devkit.tiny_models import style_generator_checkpoint
    from facts.export.onnx_export import export_onnx

    ckpt = style_generator_checkpoint(tmp_path / "g.safetensors")
    result = export_onnx(ckpt, tmp_path / "g.onnx", streaming=True)
    assert Path(result.path).is_file()
