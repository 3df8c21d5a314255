"""V's options against style cues: lookahead and label smoothing. Each is off by default (the
paper's V), stored in V's checkpoint where it changes the network, and changes what V computes
or sees."""

from __future__ import annotations

import pytest
import torch
from test_train_trainer import CONTROLS, CPU, TINY, single_thread, write_synthetic_store

from facts.datasets.store import open_dataset
from facts.train.checkpoint import build_model, load_checkpoint
from facts.train.config import ConfigError, load_config
from facts.train.networks import NetSpec, VisemeClassifier
from facts.train.train_viseme import VisemeTrainer, viseme_spec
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
    assert (cfg.net.viseme_lookahead, cfg.loss.viseme_smoothing) == (0, 0.0)
    assert viseme_spec(cfg, store) == net_spec("viseme", cfg, store)
    for bad in ("net.viseme_lookahead=-2", "loss.viseme_smoothing=1"):
        with pytest.raises(ConfigError, match=bad.split("=")[0]):
            load_config(None, [bad])


def test_lookahead_reads_k_frames_ahead_and_is_stored(store, tmp_path):
    ckpt = _train_v(store, tmp_path / "v", ["net.viseme_lookahead=3"])
    assert ckpt.specs["viseme"].viseme_lookahead == 3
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


def test_label_smoothing_softens_the_targets(store, tmp_path):
    cfg = load_config(None, TINY + ["steps=2", "loss.viseme_smoothing=0.16"])
    trainer = VisemeTrainer(cfg, store, tmp_path / "v", CPU)
    batch = trainer.sampler.sample()
    t = trainer._targets(batch.visemes)
    torch.testing.assert_close(t.sum(-1), torch.ones_like(t[..., 0]))
    assert float(t.min()) >= 0.01 - 1e-6 and float(t.max()) < float(batch.visemes.max())
    plain = VisemeTrainer(load_config(None, TINY + ["steps=2"]), store, tmp_path / "p", CPU)
    assert plain._targets(batch.visemes) is batch.visemes
