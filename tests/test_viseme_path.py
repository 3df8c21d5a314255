"""``net.viseme_path``: G's style shift of a control group depends on the visemes V reads.

Checked: the feature helpers (smoothing keeps a constant, the context blocks are the shifted
frames); the generator without its trunk is viseme-conditioned moment matching between the
recognised source combination and the target (and the identity for its own style); the
trainer's start is the ridge fit of each combination's training frames on V's features
(recomputed here independently), leaves the other controls alone, narrows the mouth's spread,
and stays put under ``gan.freeze_style_path`` while the reader stays a frozen, eval-mode V; the
checkpoint rebuilds the same network; the export runs offline and refuses ``--streaming``;
each missing prerequisite is a one-line error. The MLP map (``net.viseme_map_hidden``) keeps
the path's formula, is fitted the same way twice without touching the global random state,
starts the shift and gain at the moments of what it leaves, stays frozen and exports.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
import torch
from test_generator_options import _code, _path_only
from test_train_trainer import CPU, TINY, single_thread, store, viseme_ckpt  # noqa: F401 (fixtures)

from facts.toolkit.errors import FactsError
from facts.train import viseme_path
from facts.train.checkpoint import build_model, describe, load_checkpoint
from facts.train.config import TrainConfig, load_config
from facts.train.networks import Generator, GeneratorOptions, NetSpec, VisemeReader, combination_code
from facts.train.train_stargan import StarGANTrainer, combination_statistics
from facts.train.viseme_path import RIDGE, VisemeMap, context_features, fit_viseme_path, smooth_probs

N, AXES = 7, (3, 2)
PATH_KEYS = ["net.style_to_output=true", "net.style_scale=true", "net.style_combos=true", "gan.shift_init=data",
             "net.zero_out=true", "net.source_detach=true", "net.viseme_path=mouth", "net.viseme_context=2"]


def test_defaults_are_off():
    assert TrainConfig().net.viseme_path == "" and TrainConfig().net.viseme_context == 4


def test_smoothing_keeps_a_constant_and_context_blocks_are_shifted_frames():
    torch.manual_seed(0)
    const = torch.softmax(torch.randn(1, 1, 16), -1).expand(2, 11, 16)
    torch.testing.assert_close(smooth_probs(const), const)
    p = torch.randn(2, 11, 16)
    f = context_features(p, 2)
    assert f.shape == (2, 11, 16 * 5)
    for k, t in itertools.product(range(5), range(11)):
        src = min(max(t + k - 2, 0), 10)
        torch.testing.assert_close(f[:, t, 16 * k : 16 * (k + 1)], p[:, src])
    # A one-frame spike is spread over its neighbours: the flicker is damped.
    spike = torch.zeros(1, 9, 1)
    spike[0, 4] = 1.0
    s = smooth_probs(spike)[0, :, 0]
    assert float(s[4]) < 0.5 and float(s[3]) > 0 and float(s[5]) > 0 and abs(float(s.sum()) - 1.0) < 1e-6


def _path_generator(context: int = 1, hidden: int = 0) -> Generator:
    reader = NetSpec(kind="viseme", n_controls=4, hidden=8, enc_blocks=1, dec_blocks=1, dropout=0.2,
                     viseme_lookahead=1)
    path = VisemeReader(spec=reader, index=(0, 1, 2, 5), scale=(1.0, 2.0, 0.5, 1.0), shift=(0.0, 0.1, -0.2, 0.3),
                        columns=(0, 1, 2))
    options = GeneratorOptions(style_to_output=True, style_scale=True, style_combos=True, viseme_path=path,
                               viseme_context=context, viseme_map_hidden=hidden)
    return Generator(NetSpec(kind="generator", n_controls=N, axis_sizes=AXES, hidden=16, enc_blocks=1, dec_blocks=1,
                             generator=options))


@pytest.mark.parametrize("hidden", [0, 8])
def test_generator_path_is_viseme_conditioned_moment_matching(hidden):
    torch.manual_seed(1)
    g = _path_generator(hidden=hidden).eval()
    assert isinstance(g.viseme_map, VisemeMap) == bool(hidden)
    src, tgt = (0, 1), (2, 0)
    means, log_sds = torch.randn(6, N), 0.3 * torch.randn(6, N)
    _path_only(g, src, means, log_sds)
    with torch.no_grad():
        for param in g.viseme_map.parameters():
            param.normal_(0.0, 0.5)
        x = torch.randn(2, 9, N)
        y, _ = g(x, _code(2, tgt))
        same, _ = g(x, _code(2, src))
        m = g.viseme_map(g.viseme_features(x)).unflatten(-1, (6, N)) * g.viseme_columns
    ks, kt = src[0] * 2 + src[1], tgt[0] * 2 + tgt[1]
    ratio = torch.exp((log_sds[kt] - log_sds[ks]).clamp(-1.0, 1.0))
    want = means[kt] + m[:, :, kt] + ratio * (x - means[ks] - m[:, :, ks])
    torch.testing.assert_close(y, want, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(same, x, atol=1e-4, rtol=1e-4)
    # Only the path's columns get a viseme-dependent shift; the map matters there.
    assert float(m[..., 3:].abs().max()) == 0.0 and float(m[..., :3].abs().max()) > 1e-2


def test_reader_is_frozen_and_stays_in_eval_mode():
    g = _path_generator().train()
    assert g.training and not g.reader.training
    assert not any(p.requires_grad for p in g.reader.parameters())
    x = torch.randn(1, 6, N, requires_grad=True)
    f = g.viseme_features(x)
    assert not f.requires_grad  # the path reads V's visemes as given, no gradient through V
    with pytest.raises(ValueError, match="cannot stream"):
        g(x, _code(1, (0, 0)), torch.zeros(1, 1, 16))
    with pytest.raises(ValueError, match="viseme_path needs style_combos"):
        dataclasses.replace(g.spec.generator, style_combos=False)


def _ridge_fit(data, g, key):
    """The combination's ridge fit, recomputed from the training takes (mouth columns)."""
    takes = data.takes
    mean, std = np.asarray(data.mean, np.float64), np.asarray(data.std, np.float64)
    feats, targets = [], []
    for r in takes.in_split("train"):
        if tuple(int(v) for v in takes.styles[r]) != key:
            continue
        lo, n = int(takes.offset[r]), int(takes.length[r])
        z = (np.asarray(data.frames[lo : lo + n], np.float64) - mean) / std
        with torch.no_grad():
            f = g.viseme_features(torch.as_tensor(z, dtype=torch.float32)[None])[0].double().numpy()
        feats.append(np.concatenate([f, np.ones((n, 1))], 1))
        targets.append(z)
    f, z = np.concatenate(feats), np.concatenate(targets)
    pen = RIDGE * np.eye(f.shape[1])
    pen[-1, -1] = 0.0
    w = np.linalg.solve(f.T @ f + pen, f.T @ z)
    return w, np.log((z - f @ w).std(0))


def test_trainer_starts_from_the_ridge_fit_and_freezes_it(store, viseme_ckpt, tmp_path):  # noqa: F811
    cfg = load_config(None, TINY + ["steps=4", "val.every=4", "ckpt.every=4", "loss.mouth=viseme", "gan.n_critic=1",
                                    f"viseme_checkpoint={viseme_ckpt / 'best.safetensors'}",
                                    "gan.freeze_style_path=true", *PATH_KEYS])
    _, plain_log_sds = combination_statistics(store)
    with single_thread():
        trainer = StarGANTrainer(cfg, store, tmp_path / "g", CPU)
        g = trainer.nets["generator"]
        mouth = g.viseme_columns.nonzero().flatten().tolist()
        assert mouth == [0, 1, 2, 3]  # jawOpen, mouthClose, mouthFunnel, mouthSmileLeft
        start = {k: v.detach().clone() for k, v in g.state_dict().items()}
        v_state = build_model(load_checkpoint(viseme_ckpt / "best.safetensors")).state_dict()
        for name, value in v_state.items():
            torch.testing.assert_close(g.reader.state_dict()[name], value)
        n = len(store.control_names)
        maps = g.viseme_map.weight.detach().reshape(3, n, -1)  # [combination, control, feature]
        assert float(maps[:, 4:].abs().max()) == 0.0  # brow and eye: plain moments
        for k in range(3):
            w, log_sd = _ridge_fit(store, g, (k,))
            np.testing.assert_allclose(maps[k, mouth].T.double().numpy(), w[:-1, mouth], atol=2e-4)
            np.testing.assert_allclose(g.style_shift.weight[mouth, k].double().numpy(), w[-1, mouth], atol=2e-4)
            np.testing.assert_allclose(g.style_log_gain.weight[mouth, k].double().numpy(), log_sd[mouth], atol=2e-3)
            # The visemes explain part of each mouth control's spread.
            assert bool((g.style_log_gain.weight[mouth, k] < plain_log_sds[k, mouth]).all())
        trainer.fit()
        assert g.training and not g.reader.training
    moved = {k: float((v - start[k]).abs().max()) for k, v in g.state_dict().items()}
    for name in ("viseme_map.weight", "style_shift.weight", "style_log_gain.weight"):
        assert moved[name] == 0.0, name
    assert all(v == 0.0 for k, v in moved.items() if k.startswith("reader."))
    assert moved["trunk.inp.0.weight"] > 0.0
    ckpt = load_checkpoint(tmp_path / "g" / "final.safetensors")
    info = describe(tmp_path / "g" / "final.safetensors")
    assert any("viseme path" in line and "4 controls" in line and "+-2 frames" in line for line in info), info
    rebuilt = build_model(ckpt, "generator")
    x, code = torch.randn(1, 40, n), torch.tensor([[0.0, 0.0, 1.0]])
    with torch.no_grad():
        torch.testing.assert_close(rebuilt(x, code)[0], g.eval()(x, code)[0])


def _fit_map(target, monkeypatch) -> tuple[VisemeMap, tuple[int, float, float], list, list]:
    """A 2-combination :class:`VisemeMap` fitted by the path's own steps to ``target(f, k)``."""
    monkeypatch.setattr(viseme_path, "MAP_STEPS", 600)
    monkeypatch.setattr(viseme_path, "MAP_CHECK_EVERY", 100)
    rng = np.random.default_rng(0)
    keys, n, columns = [(0,), (1,)], 3, [0, 1]
    data = {}
    for k, key in enumerate(keys):
        takes = []
        for _ in range(6):
            f = rng.uniform(0, 1, (200, 4))
            z = rng.normal(0, 0.05, (200, n))
            z[:, columns] += target(f, k)[:, None]
            takes.append((f, z))
        data[key] = takes
    torch.manual_seed(0)
    vmap = VisemeMap(4, 16, len(keys) * n)
    maps, intercepts = viseme_path._ridge_maps(data, keys, columns, n, 4)
    with torch.no_grad():
        vmap.linear.weight.copy_(torch.as_tensor(maps, dtype=torch.float32).permute(0, 2, 1).reshape(-1, 4))
    result = viseme_path._fit_correction(vmap, data, keys, columns, n, intercepts, seed=0)
    return vmap, result, data, keys


def test_mlp_correction_learns_what_a_linear_map_cannot_and_only_then_is_kept(monkeypatch):
    # |f0 - 0.5| is not linear in the features: the correction finds it and is kept
    vmap, (steps, linear_err, kept_err), _, _ = _fit_map(lambda f, k: (k + 1) * np.abs(f[:, 0] - 0.5), monkeypatch)
    assert steps > 0 and kept_err < 0.7 * linear_err
    assert float(vmap.head.weight.detach().abs().max()) > 0.0
    # a linear target leaves the correction nothing to find: none is kept, the map is the ridge fit
    vmap, (steps, linear_err, kept_err), _, _ = _fit_map(lambda f, k: (k + 1) * f[:, 0], monkeypatch)
    assert steps == 0 and kept_err == linear_err and float(vmap.head.weight.detach().abs().max()) == 0.0


def test_mlp_map_fits_the_mouth_deterministically_and_leaves_the_random_state(store, viseme_ckpt, tmp_path,  # noqa: F811
                                                                             monkeypatch):
    monkeypatch.setattr(viseme_path, "MAP_STEPS", 300)  # the recipe's 4,000 on the tiny store: the same code
    monkeypatch.setattr(viseme_path, "MAP_CHECK_EVERY", 50)
    said: list[str] = []
    monkeypatch.setattr(StarGANTrainer, "_say", lambda self, line: said.append(line))
    cfg = load_config(None, TINY + ["steps=3", "val.every=3", "ckpt.every=3", "loss.mouth=viseme", "gan.n_critic=1",
                                    f"viseme_checkpoint={viseme_ckpt / 'best.safetensors'}",
                                    "gan.freeze_style_path=true", "net.viseme_map_hidden=16", *PATH_KEYS])
    with single_thread():
        trainer = StarGANTrainer(cfg, store, tmp_path / "g", CPU)
        g = trainer.nets["generator"]
        assert isinstance(g.viseme_map, VisemeMap)
        again = StarGANTrainer(cfg, store, tmp_path / "g2", CPU).nets["generator"]
        for name, value in g.viseme_map.state_dict().items():
            torch.testing.assert_close(again.viseme_map.state_dict()[name], value, rtol=0, atol=0)
        # both fits say the same; a correction is in the map only if one was kept
        lines = [line for line in said if line.startswith("net.viseme_map_hidden")]
        assert len(lines) == 2 and lines[0] == lines[1], said
        assert (float(g.viseme_map.head.weight.abs().max()) > 0.0) == ("correction kept after" in lines[0])
        before = torch.get_rng_state()
        fit_viseme_path(store, again, seed=5)
        assert torch.equal(before, torch.get_rng_state())
        assert not any(p.requires_grad for p in again.viseme_map.parameters())  # still frozen
        mouth = g.viseme_columns.nonzero().flatten().tolist()
        mean, std = np.asarray(store.mean, np.float64), np.asarray(store.std, np.float64)
        takes = store.takes
        for k in range(3):
            rows = [r for r in takes.in_split("train") if int(takes.styles[r][0]) == k]
            spans = [(int(takes.offset[r]), int(takes.length[r])) for r in rows]
            zs = [(np.asarray(store.frames[lo : lo + n], np.float64) - mean) / std for lo, n in spans]
            with torch.no_grad():  # V reads each take on its own, as the fit does
                m = torch.cat([g.viseme_map(g.viseme_features(torch.as_tensor(z, dtype=torch.float32)[None]))[0]
                               for z in zs])
            z = np.concatenate(zs)
            left = z[:, mouth] - m.unflatten(-1, (3, len(mean)))[:, k].double().numpy()[:, mouth]
            # the path's shift and gain start at the moments of what the map leaves
            np.testing.assert_allclose(g.style_shift.weight[mouth, k].double().numpy(), left.mean(0), atol=1e-4)
            np.testing.assert_allclose(g.style_log_gain.weight[mouth, k].double().numpy(), np.log(left.std(0)),
                                       atol=1e-3)
            # the fitted map explains the mouth better than its plain mean does
            assert np.abs(left - left.mean(0)).mean() < np.abs(z[:, mouth] - z[:, mouth].mean(0)).mean()
        start = {k: v.detach().clone() for k, v in g.viseme_map.state_dict().items()}
        trainer.fit()
    assert all(torch.equal(v, start[k]) for k, v in g.viseme_map.state_dict().items())  # frozen
    assert any("an MLP correction of width 16" in line for line in describe(tmp_path / "g" / "final.safetensors"))
    rebuilt = build_model(load_checkpoint(tmp_path / "g" / "final.safetensors"), "generator")
    x, code = torch.randn(1, 40, len(mean)), torch.tensor([[0.0, 1.0, 0.0]])
    with torch.no_grad():
        torch.testing.assert_close(rebuilt(x, code)[0], g.eval()(x, code)[0])


@pytest.mark.parametrize("drop, message", [
    ("net.style_combos=false", "net.style_combos"),
    ("viseme_checkpoint=", "viseme_checkpoint=PATH"),
    ("net.viseme_path=nose", "net.viseme_path='nose'"),
])
def test_missing_prerequisites_are_one_line_errors(store, viseme_ckpt, tmp_path, drop, message):  # noqa: F811
    keys = TINY + ["steps=2", "loss.mouth=none", f"viseme_checkpoint={viseme_ckpt / 'best.safetensors'}",
                   *PATH_KEYS, drop]
    with pytest.raises(FactsError, match=message.replace("(", r"\(")) as e:
        StarGANTrainer(load_config(None, keys), store, tmp_path / "g", CPU)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("hidden", [0, 8])
def test_export_runs_offline_and_refuses_streaming(tmp_path, hidden):
    from facts.devkit.tiny_models import data_info, style_generator_checkpoint
    from facts.export.onnx_export import export_onnx
    from facts.toolkit.rigs import mouth_indices

    names = data_info().controls
    reader = NetSpec(kind="viseme", n_controls=len(names), hidden=8, enc_blocks=1, dec_blocks=1, viseme_lookahead=2)
    path = VisemeReader(spec=reader, index=tuple(range(len(names))), scale=(1.0,) * len(names),
                        shift=(0.0,) * len(names), columns=tuple(mouth_indices("arkit", names)))
    ckpt = style_generator_checkpoint(tmp_path / "g.safetensors", style_scale=True, style_combos=True,
                                      viseme_path=path, viseme_context=2, viseme_map_hidden=hidden)
    vmap = build_model(load_checkpoint(ckpt), "generator").viseme_map
    assert isinstance(vmap, VisemeMap) == bool(hidden)
    assert all(float(p.detach().abs().max()) > 0.0 for p in vmap.parameters())  # the export's parity check sees it
    result = export_onnx(ckpt, tmp_path / "g.onnx")
    assert result.path.is_file()
    with pytest.raises(FactsError, match="net.viseme_path.*without --streaming"):
        export_onnx(ckpt, tmp_path / "s.onnx", streaming=True)
    assert not (tmp_path / "s.onnx").exists()


def test_combination_code_orders_the_map_like_the_fit():
    # fit_viseme_path walks itertools.product over the axes; the generator's code is the outer product.
    codes = [combination_code([torch.eye(3)[a][None], torch.eye(2)[b][None]])[0].argmax().item()
             for a, b in itertools.product(range(3), range(2))]
    assert codes == list(range(6))
