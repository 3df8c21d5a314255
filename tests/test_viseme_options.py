"""V's options against style cues: input gain outside the mouth, lookahead, moment-matching
augmentation and label smoothing. Each is off by default (the paper's V), stored in V's
checkpoint where it changes the network, and changes what V computes or sees."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_train_trainer import CONTROLS, CPU, TINY, single_thread, write_synthetic_store

from facts.datasets.store import open_dataset
from facts.train.checkpoint import build_model, load_checkpoint
from facts.train.config import ConfigError, load_config
from facts.train.networks import NetSpec, VisemeClassifier
from facts.train.train_stargan import StarGANTrainer
from facts.train.train_viseme import VisemeTrainer, smooth_passes, style_moments, viseme_spec
from facts.train.trainer import net_spec

MOUTH = [CONTROLS.index(c) for c in ("jawOpen", "mouthClose", "mouthFunnel", "mouthSmileLeft")]
OTHER = [CONTROLS.index(c) for c in ("browInnerUp", "eyeSquintLeft")]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return open_dataset(write_synthetic_store(tmp_path_factory.mktemp("ds") / "ds"))


def _train_v(store, run, extra: list[str]):
    cfg = load_config(None, TINY + ["steps=4", "val.every=4", "ckpt.every=4", *extra])
    with single_thread():
        VisemeTrainer(cfg, store, run, CPU).fit()
    return load_checkpoint(run / "best.safetensors")


def test_defaults_are_the_papers_v(store):
    cfg = load_config(None, [])
    assert (cfg.net.viseme_other_gain, cfg.net.viseme_lookahead) == (1.0, 0)
    assert (cfg.aug.moment_match, cfg.loss.viseme_smoothing, cfg.aug.smooth) == (0.0, 0.0, 0)
    assert viseme_spec(cfg, store) == net_spec("viseme", cfg, store)
    for bad in ("net.viseme_other_gain=-1", "net.viseme_lookahead=-2", "aug.moment_match=1.5",
                "loss.viseme_smoothing=1", "aug.smooth=-1"):
        with pytest.raises(ConfigError, match=bad.split("=")[0]):
            load_config(None, [bad])


def test_mouth_only_v_is_stored_and_ignores_other_controls(store, tmp_path):
    ckpt = _train_v(store, tmp_path / "v", ["net.viseme_other_gain=0"])
    gain = ckpt.specs["viseme"].extra["input_gain"]
    assert [gain[i] for i in MOUTH] == [1.0] * 4 and [gain[i] for i in OTHER] == [0.0, 0.0]
    net = build_model(ckpt)
    x = torch.randn(2, 30, len(CONTROLS), generator=torch.Generator().manual_seed(0))
    y = x.clone()
    y[..., OTHER] += 3.0
    with torch.no_grad():
        torch.testing.assert_close(net(x)[0], net(y)[0])
        y[..., MOUTH[0]] += 3.0
        assert float((net(x)[0] - net(y)[0]).abs().max()) > 1e-4
    plain = build_model(_train_v(store, tmp_path / "plain", []))
    y = x.clone()
    y[..., OTHER] += 3.0
    with torch.no_grad():
        assert float((plain(x)[0] - plain(y)[0]).abs().max()) > 1e-4


def test_viseme_term_reads_the_checkpoints_input_gain(store, tmp_path):
    v = tmp_path / "v"
    _train_v(store, v, ["net.viseme_other_gain=0"])
    cfg = load_config(None, TINY + ["steps=1", f"viseme_checkpoint={v / 'best.safetensors'}"])
    with single_thread():
        trainer = StarGANTrainer(cfg, store, tmp_path / "g", CPU)
    x = torch.randn(2, 30, len(CONTROLS), generator=torch.Generator().manual_seed(1))
    y = x.clone()
    y[..., OTHER] -= 2.0
    with torch.no_grad():
        torch.testing.assert_close(trainer.viseme(x)[0], trainer.viseme(y)[0])


def test_lookahead_reads_k_frames_ahead_and_is_stored(store, tmp_path):
    ckpt = _train_v(store, tmp_path / "v", ["net.viseme_lookahead=3"])
    assert ckpt.specs["viseme"].extra["lookahead"] == 3
    net = build_model(ckpt)
    x = torch.randn(1, 30, len(CONTROLS), generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        base = net(x)[0]
        assert base.shape == (1, 30, 16)
        y = x.clone()
        y[:, 14] += 2.0  # frame 14 reaches outputs 11.. (t + 3 >= 14), not 10
        d = (net(y)[0] - base).abs().amax(-1)[0]
        assert float(d[:11].max()) == 0.0 and float(d[11]) > 1e-5
    causal = VisemeClassifier(NetSpec(kind="viseme", n_controls=len(CONTROLS), hidden=8, enc_blocks=1,
                                      dec_blocks=1)).eval()
    with torch.no_grad():
        d = (causal(y)[0] - causal(x)[0]).abs().amax(-1)[0]
    assert float(d[:14].max()) == 0.0 and float(d[14]) > 1e-5
    with pytest.raises(ValueError, match="cannot stream"):
        net(x, torch.zeros(1, 1, 24))


def test_style_moments_are_the_training_splits_normalised_moments(store):
    means, sds, combos = style_moments(store)
    takes = store.takes
    for k, combo in enumerate(combos.tolist()):
        rows = [r for r in takes.in_split("train") if list(takes.styles[r]) == combo]
        x = np.concatenate([store.frames[int(takes.offset[r]) : int(takes.offset[r] + takes.length[r])]
                            for r in rows])
        z = (x - np.asarray(store.mean)) / np.asarray(store.std)
        np.testing.assert_allclose(means[k].numpy(), z.mean(0), atol=1e-4)
        np.testing.assert_allclose(sds[k].numpy(), z.std(0), atol=1e-4)


def _augmented_twice(store, tmp_path, key: str):
    """Two trainers with augmentation ``key``: the second's first batch, its augmented controls
    and the trainer; the two augmented copies must agree (the augmentation is seeded)."""
    cfg = load_config(None, TINY + ["steps=2", key])
    outs = []
    for k in range(2):
        trainer = VisemeTrainer(cfg, store, tmp_path / f"a{k}", CPU)
        batch = trainer.sampler.sample()
        outs.append(trainer._augment(batch.controls, batch.styles))
    torch.testing.assert_close(outs[0], outs[1])
    return batch, outs[1], trainer


def test_moment_match_augmentation_maps_each_window_to_some_style(store, tmp_path):
    batch, out, trainer = _augmented_twice(store, tmp_path, "aug.moment_match=1")
    x = batch.controls
    mean, sd, combos = trainer.style_mean, trainer.style_sd, trainer.style_combo
    moved = 0
    for b in range(x.shape[0]):
        own = int((batch.styles[b][None] == combos).all(-1).float().argmax())
        candidates = [(x[b] - mean[own]) * (sd[k] / sd[own]) + mean[k] for k in range(len(combos))]
        errs = [float((out[b] - c).abs().max()) for c in candidates]
        assert min(errs) < 1e-5
        moved += int(np.argmin(errs)) != own
    assert moved > 0


def test_label_smoothing_softens_the_targets(store, tmp_path):
    cfg = load_config(None, TINY + ["steps=2", "loss.viseme_smoothing=0.16"])
    trainer = VisemeTrainer(cfg, store, tmp_path / "v", CPU)
    batch = trainer.sampler.sample()
    t = trainer._targets(batch.visemes)
    torch.testing.assert_close(t.sum(-1), torch.ones_like(t[..., 0]))
    assert float(t.min()) >= 0.01 - 1e-6 and float(t.max()) < float(batch.visemes.max())
    plain = VisemeTrainer(load_config(None, TINY + ["steps=2"]), store, tmp_path / "p", CPU)
    assert plain._targets(batch.visemes) is batch.visemes


def test_smooth_passes_low_pass_each_window_its_own_number_of_times():
    x = torch.zeros(3, 9, 2)
    x[:, 4] = 1.0  # an impulse in the middle of each window
    out = smooth_passes(x, torch.tensor([0, 1, 2]))
    torch.testing.assert_close(out[0], x[0])
    torch.testing.assert_close(out[1, 3:6, 0], torch.tensor([0.25, 0.5, 0.25]))
    torch.testing.assert_close(out[2, 2:7, 1], torch.tensor([1, 4, 6, 4, 1]) / 16.0)
    torch.testing.assert_close(out.sum(1), x.sum(1))  # zero-phase, mass kept away from the edges
    edge = smooth_passes(torch.ones(1, 5, 1), torch.tensor([3]))
    torch.testing.assert_close(edge, torch.ones(1, 5, 1))  # the ends repeat, so a constant stays


def test_smooth_augmentation_is_seeded_and_leaves_labels(store, tmp_path):
    batch, out, _ = _augmented_twice(store, tmp_path, "aug.smooth=3")
    x = batch.controls
    changed = (out - x).abs().amax(dim=(1, 2)) > 1e-6
    assert changed.any() and not changed.all()  # 0 to 3 passes per window: some untouched
    torch.testing.assert_close(out.mean(1), x.mean(1), atol=0.05, rtol=0)
