"""Configuration (TOML + overrides, errors naming the key), the learning-rate schedule, EMA, seeding."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from facts.train.config import REMOVED_KEYS, ConfigError, config_to_toml, load_config, parse_override
from facts.train.ema import EMA
from facts.train.schedule import lr_at
from facts.train.seeding import capture_rng, restore_rng, seed_everything


def test_defaults_follow_paper_and_stargan():
    c = load_config()
    assert (c.net.hidden, c.net.dropout, c.batch_size, c.window, c.optim.lr) == (256, 0.4, 32, 30, 1e-4)
    assert (c.loss.lambda_cls, c.loss.lambda_cyc, c.loss.lambda_gp, c.gan.n_critic) == (1.0, 10.0, 10.0, 5)
    assert (c.optim.beta1, c.optim.beta2, c.optim.decay_start, c.loss.mouth) == (0.5, 0.999, 0.5, "viseme")


def test_file_then_overrides(tmp_path):
    f = tmp_path / "cfg.toml"
    f.write_text('steps = 100\n[optim]\nlr = 2e-4\n[loss]\nmouth = "cosine"\nviseme_weights = {p = 3}\n')
    c = load_config(f, ["optim.lr=3e-4", "gan.target_axes=emotion,actor", "style_checkpoint=runs/e/best.safetensors"])
    assert c.steps == 100 and c.optim.lr == 3e-4 and c.loss.mouth == "cosine"
    assert c.loss.viseme_weights == {"p": 3.0} and c.gan.target_axes == ["emotion", "actor"]
    assert c.style_checkpoint == "runs/e/best.safetensors"


def test_toml_round_trip(tmp_path):
    c = load_config(None, ["optim.lr=3e-4", "loss.viseme_weights={p=2.5, f=1.5}", 'gan.target_axes=["a b"]',
                           'style_checkpoint=C:\\x "y".safetensors'])
    f = tmp_path / "merged.toml"
    f.write_text(config_to_toml(c))
    assert load_config(f) == c


@pytest.mark.parametrize("override, message", [
    ("optim.lrr=1", "unknown key 'optim.lrr'"),
    ("bogus=1", "unknown key 'bogus'"),
    ("optim.lr=fast", "optim.lr: expected a number"),
    ("steps=1.5", "steps: expected an integer"),
    ("compile=yes", "compile: expected true or false"),
    ("net=3", "net: expected a table"),
    ("precision=fp16", "precision: expected one of auto, bf16, fp32"),
    ("loss.mouth=l1", "loss.mouth: expected one of viseme, cosine, none"),
    ("loss.viseme_weights={p='x'}", "loss.viseme_weights.p: expected a number"),
    ("steps", "expected key=value"),
    ("optim.lr=-1", "optim.lr: expected a number > 0, got -1.0"),
    ("net.dropout=1", "net.dropout: expected a number in .0, 1.,"),
    ("net.hidden=0", "net.hidden: expected an integer >= 1"),
    ("gan.n_critic=0", "gan.n_critic: expected an integer >= 1"),
    ("steps=-5", "steps: expected a number >= 0"),
    ("optim.lr=nan", "optim.lr: expected a number > 0"),
    ("loss.viseme_weights={p=inf}", "loss.viseme_weights.p: expected a finite number"),
])
def test_override_errors_name_the_key(override, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace("[", r"\[")):
        load_config(None, [override])


def test_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[optim]\nlr = 'x'\n")
    with pytest.raises(ConfigError, match=r"bad.toml: optim.lr: expected a number"):
        load_config(bad)
    broken = tmp_path / "broken.toml"
    broken.write_text("steps = = 3\n")
    with pytest.raises(ConfigError, match="broken.toml: not valid TOML"):
        load_config(broken)
    with pytest.raises(ConfigError, match="no such configuration file"):
        load_config(tmp_path / "missing.toml")
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"steps = 3\n\xff\xfe\n")
    with pytest.raises(ConfigError, match="binary.toml: not UTF-8 text"):
        load_config(binary)
    with pytest.raises(ConfigError, match="is a directory"):
        load_config(tmp_path)


# What every config.toml of a run directory written before these keys were removed holds.
OLD_RUN_CONFIG = """gru_kernel = "native"
[net]
viseme_other_gain = 1.0
code_after_gru = false
[loss]
cyc_warmup_steps = 0
[gan]
g_lr_scale = 1.0
d_lr_scale = 1.0
[aug]
style_shift = 0.0
gain = 0.0
moment_match = 0.0
smooth = 0
"""


def test_removed_keys_at_their_old_default_still_load(tmp_path):
    old = tmp_path / "config.toml"
    old.write_text(OLD_RUN_CONFIG + "[optim]\nlr = 3e-4\n")
    assert load_config(old) == load_config(None, ["optim.lr=3e-4"])
    assert load_config(None, ["gru_kernel=native", "aug.smooth=0", "net.code_after_gru=false"]) == load_config()
    assert set(REMOVED_KEYS) == {"gru_kernel", "net.viseme_other_gain", "net.code_after_gru", "loss.cyc_warmup_steps",
                                 "gan.g_lr_scale", "gan.d_lr_scale", "aug.style_shift", "aug.gain",
                                 "aug.moment_match", "aug.smooth"}
    assert "aug" not in config_to_toml(load_config()) and "gru_kernel" not in config_to_toml(load_config())


@pytest.mark.parametrize("override", ['gru_kernel="fused"', "net.code_after_gru=true", "net.viseme_other_gain=0",
                                      "loss.cyc_warmup_steps=100", "gan.g_lr_scale=0.3", "gan.d_lr_scale=2",
                                      "aug.style_shift=0.5", "aug.gain=0.3", "aug.moment_match=0.5", "aug.smooth=3"])
def test_a_removed_key_set_otherwise_is_one_line_naming_it(override, tmp_path):
    key = override.split("=")[0]
    with pytest.raises(ConfigError, match=rf"^override '{override}': {key} was removed .*delete it") as e:
        load_config(None, [override])
    assert "\n" not in str(e.value)
    section, _, name = key.rpartition(".")
    f = tmp_path / "recipe.toml"
    f.write_text((f"[{section}]\n" if section else "") + f"{name} = {override.split('=')[1]}\n")
    with pytest.raises(ConfigError, match=rf"recipe.toml: {key} was removed"):
        load_config(f)


def test_a_table_of_removed_keys_still_refuses_unknown_ones():
    with pytest.raises(ConfigError, match="unknown key 'aug.bogus'"):
        load_config(None, ["aug.bogus=0"])


def test_parse_override_values():
    assert parse_override("optim.lr=3e-4") == (["optim", "lr"], 3e-4)
    assert parse_override("device=cuda:1") == (["device"], "cuda:1")
    assert parse_override("compile=true") == (["compile"], True)


def test_lr_schedule():
    assert lr_at(0, 1.0, 100) == 1.0 and lr_at(49, 1.0, 100) == 1.0
    assert lr_at(75, 1.0, 100) == pytest.approx(0.5)
    assert lr_at(99, 1.0, 100) == pytest.approx(0.02)
    assert lr_at(99, 1.0, 100, decay_start=1.0) == 1.0
    assert lr_at(0, 1.0, 100, warmup_steps=4) == 0.25 and lr_at(3, 1.0, 100, warmup_steps=4) == 1.0
    assert all(lr_at(s, 1.0, 100) >= lr_at(s + 1, 1.0, 100) for s in range(10, 99))


def test_ema_follows_weights():
    net = torch.nn.Linear(2, 2)
    ema = EMA(net, 0.5)
    start = net.weight.detach().clone()
    with torch.no_grad():
        net.weight.add_(2.0)
    ema.update(net)
    torch.testing.assert_close(ema.model.weight, start + 1.0)
    assert not ema.model.weight.requires_grad
    with pytest.raises(ValueError):
        EMA(net, 1.0)


def test_rng_capture_restores_every_generator():
    seed_everything(3)
    state = capture_rng()
    a = (random.random(), np.random.rand(), torch.rand(1).item())
    restore_rng(state)
    assert (random.random(), np.random.rand(), torch.rand(1).item()) == a
    assert isinstance(state["torch"], torch.Tensor)


def test_rng_state_loads_without_pickled_code(tmp_path):
    seed_everything(5)
    path = tmp_path / "rng.pt"
    torch.save(capture_rng(), path)
    state = torch.load(path, weights_only=True)
    expected = torch.rand(3)
    restore_rng(state)
    assert torch.equal(torch.rand(3), expected)
