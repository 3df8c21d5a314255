"""A viseme classifier from another dataset of the same rig, and the motion-keeping term."""

from __future__ import annotations

import dataclasses
import json
import os
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from test_train_trainer import CONTROLS, CPU, TINY, write_synthetic_store

from facts.datasets.store import fingerprint, open_dataset
from facts.render.plots import read_training_log
from facts.toolkit.errors import FactsError
from facts.toolkit.hashing import file_sha256
from facts.train.checkpoint import DataInfo, save_checkpoint
from facts.train.config import load_config
from facts.train.foreign_classifier import ForeignInput, load_foreign_viseme
from facts.train.motion_loss import motion_columns, motion_loss
from facts.train.networks import NetSpec, VisemeClassifier
from facts.train.train_stargan import StarGANTrainer

os.environ.setdefault("FACTS_NO_PROGRESS", "1")

V_CONTROLS = ("mouthClose", "jawOpen", "mouthFunnel")  # another order, and a subset of CONTROLS


def _viseme_checkpoint(path, controls=V_CONTROLS, rig="arkit", fps=60.0):
    torch.manual_seed(0)
    net = VisemeClassifier(NetSpec(kind="viseme", n_controls=len(controls), hidden=8, enc_blocks=1, dec_blocks=1))
    n = len(controls)
    data = DataInfo(controls=tuple(controls), rig=rig, fps=fps, style_axes=(("emotion", ("a", "b")),),
                    mean=np.linspace(0.1, 0.3, n, dtype=np.float32), std=np.linspace(0.5, 2.0, n, dtype=np.float32),
                    minimum=np.zeros(n, np.float32), maximum=np.ones(n, np.float32), fingerprint="f" * 64)
    save_checkpoint(path, "viseme", {"viseme": net.eval()}, data, {"window": 30}, step=7)
    return path, net.eval(), data


def _store(**kw):
    n = len(CONTROLS)
    base = {"control_names": CONTROLS, "rig": "arkit", "fps": 60.0, "path": "ds",
            "mean": np.arange(n, dtype=np.float32) * 0.1, "std": np.linspace(1.0, 3.0, n).astype(np.float32)}
    return SimpleNamespace(**{**base, **kw})


def test_foreign_viseme_maps_controls_by_name_and_uses_its_own_normalisation(tmp_path):
    path, net, data = _viseme_checkpoint(tmp_path / "v.safetensors")
    store = _store()
    v = load_foreign_viseme(str(path), store, torch.device("cpu"))
    assert isinstance(v, ForeignInput) and not any(p.requires_grad for p in v.parameters())
    x = torch.randn(2, 30, len(CONTROLS))  # the dataset's normalised units
    raw = x * torch.as_tensor(store.std) + torch.as_tensor(store.mean)
    cols = [CONTROLS.index(c) for c in V_CONTROLS]
    own = (raw[..., cols] - torch.as_tensor(data.mean)) / torch.as_tensor(data.std)
    with torch.no_grad():
        torch.testing.assert_close(v(x)[0], net(own)[0], atol=1e-5, rtol=1e-5)


def test_foreign_viseme_with_the_same_controls_and_statistics_is_v_itself(tmp_path):
    path, _, data = _viseme_checkpoint(tmp_path / "v.safetensors")
    store = _store(control_names=V_CONTROLS, mean=data.mean, std=data.std)
    assert not isinstance(load_foreign_viseme(str(path), store, torch.device("cpu")), ForeignInput)


@pytest.mark.parametrize("change, message", [
    ({"rig": "metahuman"}, r"reads rig 'arkit' \(3 controls\), dataset ds is rig 'metahuman'"),
    ({"fps": 30.0}, "trained at 60 fps, dataset ds is at 30 fps"),
    ({"control_names": ("jawOpen", "mouthFunnel", "browInnerUp")}, "lacks 1 control.*: mouthClose$"),
])
def test_foreign_viseme_refuses_what_does_not_fit_in_one_line(tmp_path, change, message):
    path, _, _ = _viseme_checkpoint(tmp_path / "v.safetensors")
    n = len(change.get("control_names", CONTROLS))
    store = _store(**change, mean=np.zeros(n, np.float32), std=np.ones(n, np.float32))
    with pytest.raises(FactsError, match=message) as e:
        load_foreign_viseme(str(path), store, torch.device("cpu"))
    assert "\n" not in str(e.value)


def test_motion_loss_ignores_a_level_shift_and_counts_lost_or_added_motion():
    torch.manual_seed(0)
    x = torch.randn(4, 30, 3).cumsum(1)
    cols = [0, 2]
    assert motion_loss(x, x + torch.tensor([1.0, -2.0, 3.0]), cols).item() == pytest.approx(0.0, abs=1e-9)
    still = x.mean(1, keepdim=True).expand_as(x)
    assert motion_loss(x, still, cols).item() == pytest.approx(1.0, rel=1e-4)  # all motion erased
    noisy = x.clone()
    noisy[..., 1] += torch.randn(4, 30)  # noise on a column the term does not watch
    assert motion_loss(x, noisy, cols).item() == pytest.approx(0.0, abs=1e-9)
    assert motion_loss(x, x + torch.randn_like(x), cols).item() > 0.1


def test_motion_columns_by_rig_group():
    assert motion_columns("arkit", CONTROLS, "mouth") == [0, 1, 2, 3]
    assert motion_columns("arkit", CONTROLS, "jaw") == [0]
    assert motion_columns("arkit", CONTROLS, "all") == list(range(len(CONTROLS)))
    with pytest.raises(FactsError, match="loss.motion_group='tongue'"):
        motion_columns("arkit", CONTROLS, "tongue")


def _without_visemes(tmp_path):
    ds = write_synthetic_store(tmp_path / "ds")
    takes = json.loads((ds / "takes.json").read_text())
    takes["has_visemes"] = [False] * len(takes["has_visemes"])
    (ds / "takes.json").write_text(json.dumps(takes))
    # re-sign the store as a build would, so the open-time hash check still guards the rest
    meta = json.loads((ds / "meta.json").read_text())
    meta["files"]["takes.json"] = file_sha256(ds / "takes.json")
    meta["fingerprint"] = fingerprint(meta)
    (ds / "meta.json").write_text(json.dumps(meta))
    return open_dataset(ds)


def test_stargan_on_takes_without_audio_uses_a_foreign_v_and_says_so(tmp_path, capsys):
    store = _without_visemes(tmp_path)
    path, _, _ = _viseme_checkpoint(tmp_path / "v.safetensors")
    cfg = load_config(None, TINY + ["steps=4", "gan.n_critic=1", "val.every=4", "ckpt.every=4",
                                    f"viseme_checkpoint={path}", "loss.lambda_motion=2"])
    StarGANTrainer(cfg, store, tmp_path / "g", CPU).fit()
    err = capsys.readouterr().err
    assert f"has no visemes of its own: the viseme loss uses V from {path}" in err and "step 7" in err
    rows = [r for r in read_training_log(tmp_path / "g" / "metrics.jsonl") if r["phase"] == "train"]
    assert rows[-1]["g_motion"] > 0 and rows[-1]["g_mouth"] > 0


def test_stargan_without_v_on_takes_without_audio_points_to_a_synthetic_corpus(tmp_path):
    store = _without_visemes(tmp_path)
    with pytest.raises(FactsError, match="same rig with audio, e.g. facts synth"):
        StarGANTrainer(load_config(None, TINY + ["steps=2"]), store, tmp_path / "g", CPU)
    path, _, _ = _viseme_checkpoint(tmp_path / "v.safetensors", rig="metahuman")
    with pytest.raises(FactsError, match="reads rig 'metahuman'"):
        StarGANTrainer(load_config(None, TINY + ["steps=2", f"viseme_checkpoint={path}"]), store, tmp_path / "g", CPU)


def test_motion_weight_is_a_checked_config_key():
    assert load_config(None, []).loss.lambda_motion == 0.0
    assert dataclasses.asdict(load_config(None, ["loss.lambda_motion=3", "loss.motion_group=jaw"]).loss)[
        "motion_group"] == "jaw"
    with pytest.raises(FactsError, match="lambda_motion"):
        load_config(None, ["loss.lambda_motion=-1"])


def test_the_earlier_real_take_recipe_loads_and_never_drops_the_mouth_term():
    from conftest import ROOT

    # real-takes.toml keeps the speech another way: its G holds the mouth's moving controls to the statistic
    for path in [ROOT / "recipes" / "real-emotion.toml"]:
        cfg = load_config(path)
        assert cfg.loss.mouth in ("viseme", "cosine"), path
        assert cfg.loss.lambda_motion > 0, path
        # the jaw passes through a per-take gain about the closed jaw, so its speech stays
        assert (cfg.net.source_pool, cfg.net.affine_group, cfg.net.affine_pivot) == ("sequence", "jaw", "rest"), path


def test_motion_loss_counts_excursions_outside_the_exported_range():
    x = torch.zeros(1, 5, 2)
    x[0, :, 0] = torch.tensor([0.0, 0.5, 0.0, 0.5, 0.0])
    low, high = torch.tensor([-1.0, -1.0]), torch.tensor([1.0, 1.0])
    assert motion_loss(x, x - 0.5, [0], low, high).item() == pytest.approx(0.0, abs=1e-9)
    below = motion_loss(x, x - 2.0, [0], low, high).item()  # motion kept, but the export would clamp it away
    assert below == pytest.approx(((x[0, :, 0] - 2.0 + 1.0).clamp_max(0) ** 2).mean().item(), rel=1e-5)


# -- the closure-keeping term (facts.train.closure_loss) -------------------------------------

def _gap_coefficients():
    from facts.statistics.closure import LipGapModel

    # gap = 0.044 (jawOpen - mouthClose), the bundled ARKit face's two main terms
    coef = tuple(0.044 if c == "jawOpen" else -0.044 if c == "mouthClose" else 0.0 for c in CONTROLS)
    return LipGapModel(CONTROLS, 0.0, tuple(coef), "face")


def test_closure_loss_is_zero_when_closures_are_kept_and_grows_as_they_open():
    from facts.train.closure_loss import closure_loss, lip_gap

    g = _gap_coefficients()
    coef = torch.as_tensor(g.for_controls(CONTROLS), dtype=torch.float32)
    n = len(CONTROLS)
    mean, std = torch.full((n,), 0.1), torch.full((n,), 0.05)
    jaw = CONTROLS.index("jawOpen")
    torch.manual_seed(0)
    raw = torch.full((2, 30, n), 0.1)
    raw[..., jaw] = 0.1 + 0.2 * (torch.rand(2, 30) > 0.5)  # half the frames open (8.8 mm), half closed (0)
    x = (raw - mean) / std
    closed_in = lip_gap(x, mean, std, 0.0, coef) < 0.003
    assert 0 < int(closed_in.sum()) < 60
    assert closure_loss(x, x, mean, std, 0.0, coef, 0.003).item() == 0.0  # the input itself keeps them
    # opening every frame costs; opening more costs more; frames open in the input are free to close
    losses = []
    for extra in (0.05, 0.1, 0.2):
        y = x.clone()
        y[..., jaw] += extra / 0.05
        losses.append(closure_loss(x, y, mean, std, 0.0, coef, 0.003).item())
    assert 0 < losses[0] < losses[1] < losses[2]
    shut = x.clone()
    shut[..., jaw] = (0.1 - 0.1) / 0.05
    assert closure_loss(x, shut, mean, std, 0.0, coef, 0.003).item() == 0.0
    y = x.clone().requires_grad_(True)
    z = y.clone()
    z[..., jaw] = z[..., jaw] + 3.0
    closure_loss(x, z, mean, std, 0.0, coef, 0.003).backward()
    assert y.grad[..., jaw][closed_in].gt(0).all() and y.grad[..., jaw][~closed_in].eq(0).all()


def test_closure_loss_without_closed_input_frames_is_zero_and_coefficients_must_fit():
    from facts.train.closure_loss import closure_loss

    g = _gap_coefficients()
    n = len(CONTROLS)
    x = torch.zeros(1, 10, n)
    x[..., CONTROLS.index("jawOpen")] = 5.0  # wide open everywhere
    y = x + 1.0
    y.requires_grad_(True)
    coef = torch.as_tensor(g.for_controls(CONTROLS), dtype=torch.float32)
    loss = closure_loss(x, y, torch.zeros(n), torch.ones(n), 0.0, coef, 0.003)
    assert loss.item() == 0.0 and loss.requires_grad
    with pytest.raises(FactsError, match=r"a lip-gap model for other controls \(6\) than the data's \(3\)"):
        g.for_controls(CONTROLS[:3])


def test_stargan_closure_term_needs_the_lip_gap_and_logs_it(tmp_path):
    store = open_dataset(write_synthetic_store(tmp_path / "ds"))
    cfg = load_config(None, TINY + ["steps=2", "gan.n_critic=1", "val.every=2", "ckpt.every=2", "loss.mouth=none",
                                    "loss.lambda_closure=5"])
    with pytest.raises(FactsError, match="loss.lambda_closure needs the face mesh's lip gap"):
        StarGANTrainer(cfg, store, tmp_path / "run", env=CPU)
    trainer = StarGANTrainer(cfg, store, tmp_path / "run", env=CPU, lip_gap=_gap_coefficients())
    trainer.fit()
    rows = read_training_log(tmp_path / "run" / "metrics.jsonl")
    assert any("g_closure" in r for r in rows if r["phase"] == "train")
    assert "closures_kept" in [r for r in rows if r["phase"] == "val"][-1]
