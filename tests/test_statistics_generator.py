"""A generator on a statistical base (net.base = moments): it starts as the statistic, keeps closures,
keeps the speech's slow motion, trains, exports and transfers with the take's own style."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from facts.cli import main
from facts.datasets.store import open_dataset
from facts.datasets.styles import one_hot
from facts.devkit.stores import emotion_takes
from facts.evaluation.metrics import lip_gap_model
from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
from facts.statistics.closure import CLOSED_GAP
from facts.statistics.fit import StyleStatistics
from facts.statistics.methods import transfer_by_statistics
from facts.toolkit.arkit import ARKIT_52
from facts.toolkit.errors import FactsError
from facts.toolkit.formats import read_clip
from facts.toolkit.rigs import control_key, mouth_indices
from facts.train.config import load_config
from facts.train.networks import GeneratorOptions
from facts.train.statistics_path import (
    JITTER_MAX_GAIN,
    MomentBase,
    binomial_smooth,
    clip_to_span,
    keep_jitter,
    still_share,
)
from facts.train.train_stargan import StarGANTrainer

CPU = None
RECIPE = ["net.base=moments", "net.still_only=true", "net.keep_closures=true", "net.hidden=16",
          "net.enc_blocks=0", "net.dec_blocks=1", "net.dropout=0", "loss.mouth=none", "loss.lambda_cyc=0",
          "loss.lambda_residual=10", "loss.lambda_jitter=1", "loss.lambda_cls=10",
          "gan.n_critic=2", "batch_size=8", "window=60", "val.every=0", "log.every=0", "threads=1"]


def _take(rng: np.random.Generator, emotion: str, frames: int = 480) -> np.ndarray:
    """ARKit takes: 'calm' sits low and moves slowly, 'keen' smiles and blinks; both close the lips."""
    x = np.zeros((frames, len(ARKIT_52)), np.float32)
    t = np.arange(frames) / 60.0
    col = {n: i for i, n in enumerate(ARKIT_52)}
    speech = 0.5 + 0.5 * np.sin(2 * np.pi * 3.0 * t + rng.uniform(0, 6))
    x[:, col["jawOpen"]] = 0.25 * speech * (np.sin(2 * np.pi * 0.4 * t) > -0.3)
    level, quick = (0.1, 0.5) if emotion == "calm" else (0.5, 4.0)
    x[:, col["mouthSmileLeft"]] = x[:, col["mouthSmileRight"]] = level + 0.05 * np.sin(2 * np.pi * 0.2 * t)
    x[:, col["browInnerUp"]] = 0.3 + 0.1 * np.sin(2 * np.pi * quick * t + rng.uniform(0, 6))
    x[:, col["eyeBlinkLeft"]] = x[:, col["eyeBlinkRight"]] = (np.sin(2 * np.pi * quick * 0.3 * t) > 0.95) * 0.9
    x = np.clip(x + rng.normal(0, 0.003, x.shape), 0, 1)
    # a control the calm performer never moves, and the keen one does
    x[:, col["cheekPuff"]] = 0.0 if emotion == "calm" else 0.2 + 0.1 * np.sin(2 * np.pi * 1.3 * t)
    return x.astype(np.float32)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("stats-g")
    rng = np.random.default_rng(0)
    takes = [(f"{e}{k}", e, _take(rng, e)) for k, e in enumerate(("calm", "keen") * 3)]
    manifest = emotion_takes(d, takes, held_out=2)
    assert main(["build-dataset", str(manifest), "-o", str(d / "ds"), "--styles", "emotion"]) == 0
    return d


def _lifted(data, out_dir, name: str, lifts: dict[str, float]):
    """Take ``name`` of the fixture written again with ``lifts`` (ARKit control -> amount) added: the
    same take by a performer whose face sits higher there."""
    from facts.toolkit.formats import write_clip

    clip = read_clip(data / f"{name}.csv")
    keyed = {control_key(c): v for c, v in lifts.items()}
    up = np.array([keyed.get(control_key(n), 0.0) for n in clip.names])
    tag = "-".join(f"{c}{v:g}" for c, v in sorted(lifts.items()))
    path = out_dir / f"{name}-{tag}.csv"
    write_clip(clip.replace(values=(clip.values + up).astype(np.float32)), path)
    return path


def _trainer(store, run, extra=()):
    gap = lip_gap_model(BlendshapeMesh.load(default_mesh_dir()), store.control_names)
    lips = gap
    return StarGANTrainer(load_config(None, RECIPE + list(extra)), store, run, CPU, lip_gap=lips)


@pytest.mark.parametrize("beyond", [0.0, 0.4])
def test_it_starts_as_closure_safe_moment_matching(data, tmp_path, beyond):
    # beyond > 0: a performer whose brows reach past every training take's, kept as the method keeps them
    store = open_dataset(data / "ds")
    trainer = _trainer(store, tmp_path / "g", ["steps=1"])
    g = trainer.nets["generator"].eval()
    stats = StyleStatistics.from_store(store).with_lip_gap(lip_gap_model(BlendshapeMesh.load(default_mesh_dir()),
                                                                        store.control_names))
    row = int(store.takes.in_split("train")[0])
    lo, n = int(store.takes.offset[row]), int(store.takes.length[row])
    x = np.asarray(store.frames[lo : lo + n], np.float64)
    x[:, list(ARKIT_52).index("browInnerUp")] += beyond
    src = int(store.takes.styles[row][0])
    code = torch.as_tensor(np.concatenate([one_hot(np.array([[src]]), store.style_axes),
                                           one_hot(np.array([[1 - src]]), store.style_axes)], -1))
    z = torch.as_tensor(((x - store.mean) / store.std)[None], dtype=torch.float32)
    with torch.no_grad():
        y = g(z, code)[0][0].numpy() * store.std + store.mean
    labels = store.style_axes[0][1]
    expected = transfer_by_statistics(x, stats, {"emotion": labels[src]}, {"emotion": labels[1 - src]}, "moments")
    assert np.abs(y - expected).max() < 1e-3
    assert np.abs(y - x).max() > 0.2  # it does move the take


@pytest.mark.parametrize("group", ["", "mouth"])
def test_it_keeps_closures_and_moves_only_what_the_input_leaves_still(data, tmp_path, group):
    # group "mouth": only the mouth's moving controls keep the statistic; the brows' motion is G's too
    store = open_dataset(data / "ds")
    trainer = _trainer(store, tmp_path / "g", ["steps=1"] + ([f"net.still_only_group={group}"] if group else []))
    g = trainer.nets["generator"].eval()
    torch.manual_seed(0)
    with torch.no_grad():  # a residual that would open every mouth and move everything
        g.out.weight.normal_(0, 1.0)
        g.out.bias.fill_(1.0)
    gap = lip_gap_model(BlendshapeMesh.load(default_mesh_dir()), store.control_names)
    labels = store.style_axes[0][1]
    row = next(int(r) for r in store.takes.in_split("train") if labels[int(store.takes.styles[r][0])] == "calm")
    lo, n = int(store.takes.offset[row]), int(store.takes.length[row])
    x = np.asarray(store.frames[lo : lo + n], np.float64)
    calm, keen = labels.index("calm"), labels.index("keen")
    code = torch.as_tensor(np.concatenate([one_hot(np.array([[calm]]), store.style_axes),
                                           one_hot(np.array([[keen]]), store.style_axes)], -1))
    z = torch.as_tensor(((x - store.mean) / store.std)[None], dtype=torch.float32)
    with torch.no_grad():
        y = g(z, code)[0][0].numpy() * store.std + store.mean
        base = g.start(z, code)[0].numpy() * store.std + store.mean
    shut = gap.gap(x) < CLOSED_GAP
    assert shut.sum() > 50 and (gap.gap(y)[shut] < CLOSED_GAP).all()
    # what moves in the input keeps the statistic's transfer; what is still gets motion, within the
    # target style's spread and about the statistic's level
    names = list(store.control_names)
    brow, puff, jaw = names.index("browInnerUp"), names.index("cheekPuff"), names.index("jawOpen")
    assert np.abs(y[:, jaw] - base[:, jaw])[~shut].max() < 1e-4
    brow_sd = StyleStatistics.from_store(store).moments({0: keen}).sd[brow]
    if group:
        assert np.abs(y[:, brow] - base[:, brow]).max() > 0.1 * brow_sd
        assert type(g.options).from_json(g.options.to_json()) == g.options  # the group survives a checkpoint
    else:
        assert np.abs(y[:, brow] - base[:, brow]).max() < 1e-4
    keen_sd = StyleStatistics.from_store(store).moments({0: keen}).sd[puff]
    assert y[:, puff].std() > 0.1 * keen_sd
    assert np.abs(y[:, puff] - base[:, puff]).max() <= keen_sd + 1e-5
    assert abs(y[:, puff].mean() - base[:, puff].mean()) < 0.05 * keen_sd


@pytest.mark.parametrize("mouth_below", [0.0, 1e-4])
def test_the_mouth_may_count_as_still_below_its_own_spread(data, tmp_path, mouth_below):
    # still_below 1e-3 lets G reach controls that barely move; mouth_still_below 1e-4 keeps every
    # mouth control that moves by the evaluation's measure (1e-3) on the statistic, at transfer time
    store = open_dataset(data / "ds")
    extra = ["steps=1", "net.still_below=1e-3"] + ([f"net.mouth_still_below={mouth_below}"] if mouth_below else [])
    g = _trainer(store, tmp_path / "g", extra).nets["generator"].eval()
    torch.manual_seed(0)
    with torch.no_grad():
        g.out.weight.normal_(0, 1.0)
        g.out.bias.fill_(1.0)
    labels = store.style_axes[0][1]
    row = next(int(r) for r in store.takes.in_split("train") if labels[int(store.takes.styles[r][0])] == "calm")
    lo, n = int(store.takes.offset[row]), int(store.takes.length[row])
    x = np.asarray(store.frames[lo : lo + n], np.float64)
    z = torch.as_tensor(((x - store.mean) / store.std)[None], dtype=torch.float32)
    code = torch.as_tensor(np.concatenate([one_hot(np.array([[labels.index("calm")]]), store.style_axes),
                                           one_hot(np.array([[labels.index("keen")]]), store.style_axes)], -1))
    with torch.no_grad():
        moved = np.abs(g(z, code)[0][0].numpy() - g.start(z, code)[0].numpy()).max(0) * store.std
        trained = np.abs(g.train()(z, code)[0][0].numpy() - g.start(z, code)[0].numpy()).max(0) * store.std
    names = list(store.control_names)
    coef = lip_gap_model(BlendshapeMesh.load(default_mesh_dir()), names).coefficients
    mouth = set(mouth_indices(store.rig, names))
    barely = (x.std(0) > 1.2e-3) & (x.std(0) < 5e-3)  # moves by the evaluation's measure, only just
    quiet_mouth = [c for c in mouth if barely[c] and coef[c] == 0]  # off the lip gap: no closure keeping
    quiet_other = [c for c in range(len(names)) if barely[c] and c not in mouth]
    assert quiet_mouth and quiet_other
    assert moved[quiet_other].min() > 1e-5
    assert trained[quiet_mouth].min() > 1e-5  # training windows give the mouth's quiet controls to G either way
    if mouth_below:
        assert moved[quiet_mouth].max() < 1e-7
        assert type(g.options).from_json(g.options.to_json()) == g.options
    else:
        assert moved[quiet_mouth].min() > 1e-5


def test_a_gain_floor_keeps_a_share_of_the_speech_motion(data, tmp_path):
    # moment matching to a style whose takes barely move a control scales its motion toward nothing;
    # net.mouth_gain_floor keeps at least that share of it on the mouth's speech controls (jaw, lips'
    # articulation, tongue), and only there: a smile or a frown keeps moment matching's gain
    store = open_dataset(data / "ds")
    g = _trainer(store, tmp_path / "g", ["steps=1", "net.mouth_gain_floor=0.5"]).nets["generator"].eval()
    names = list(store.control_names)
    speech = {names.index(c) for c in ("jawOpen", "mouthClose", "mouthFunnel", "mouthPucker", "mouthRollLower",
                                       "mouthShrugUpper", "mouthLowerDownLeft", "mouthUpperUpRight", "tongueOut")}
    assert speech <= set(g.options.gain_floor_columns) <= set(mouth_indices(store.rig, names))
    assert not {names.index(c) for c in ("mouthSmileLeft", "mouthFrownRight", "mouthPressLeft",
                                         "mouthStretchLeft", "mouthLeft")} & set(g.options.gain_floor_columns)
    floored = sorted(g.options.gain_floor_columns)
    assert type(g.options).from_json(g.options.to_json()) == g.options
    n = len(names)
    with torch.no_grad():
        g.base.mean.zero_()
        g.base.sd.fill_(1.0)
        g.base.sd[1] = 0.1  # the second style barely moves anything
        g.base.low.fill_(-1e4)  # no clip to the training range here
        g.base.high.fill_(1e4)
    x = torch.as_tensor(np.random.default_rng(0).normal(0, 1, (1, 240, n)), dtype=torch.float32)
    code = torch.as_tensor(np.concatenate([one_hot(np.array([[0]]), store.style_axes),
                                           one_hot(np.array([[1]]), store.style_axes)], -1))
    with torch.no_grad():
        y = g.start(x, code)[0].numpy()
    kept = y.std(0) / x[0].numpy().std(0)
    assert np.allclose(kept[floored], 0.5, rtol=1e-4)
    assert np.allclose(np.delete(kept, floored), 0.1, rtol=1e-4)
    with torch.no_grad():  # back to the first style: the gain is 10, over the floor
        back = g.start(x, torch.cat([code[:, 2:], code[:, :2]], -1))[0].numpy().std(0) / x[0].numpy().std(0)
    assert np.allclose(back, 10.0, rtol=1e-4)


def _jitter(r: torch.Tensor) -> torch.Tensor:
    return (r[:, 2:] - 2 * r[:, 1:-1] + r[:, :-2]).abs().mean(dim=1)[0]


def test_keep_jitter_gives_each_control_the_inputs_jitter_through_its_fast_band_alone() -> None:
    g = torch.Generator().manual_seed(0)
    t = torch.arange(600, dtype=torch.float64) / 60
    slow = torch.sin(2 * torch.pi * 0.5 * t)
    x = torch.stack([slow + 0.05 * torch.randn(600, generator=g, dtype=torch.float64) for _ in range(4)], -1)[None]
    x[..., 2] = 0.3  # the input holds this control still: nothing to give back
    calm = binomial_smooth(x, 3) * 0.6 + 1.0  # a calmer style: smaller and smoother
    calm[..., 3] = -1.0  # and one control the transfer holds still on purpose
    out = keep_jitter(x, calm, 5)
    assert torch.allclose(_jitter(out)[:2], _jitter(x)[:2], rtol=1e-4)
    assert _jitter(calm)[0] < 0.5 * _jitter(x)[0]
    assert torch.equal(out[..., 2:], calm[..., 2:])
    # only the fast band changed: the output minus the transfer is a multiple of the transfer's fast band
    fast = (calm - binomial_smooth(calm, 5))[..., :2]
    gain = ((out[..., :2] - calm[..., :2]) * fast).sum(1) / (fast * fast).sum(1)
    assert torch.allclose(out[..., :2] - calm[..., :2], gain[:, None] * fast, atol=1e-9) and bool((gain > 0).all())
    # a jittery transfer is calmed down to the input's jitter; no band at all cannot be made jittery
    rough = x + 0.2 * torch.randn(x.shape, generator=g, dtype=torch.float64)
    assert torch.allclose(_jitter(keep_jitter(x, rough, 5))[:2], _jitter(x)[:2], rtol=1e-4)
    faint = binomial_smooth(x, 3) * 0.02  # a fast band too faint to give back all of the input's jitter
    band = (faint - binomial_smooth(faint, 5))[..., :2]
    gain = ((keep_jitter(x, faint, 5)[..., :2] - faint[..., :2]) * band).sum(1) / (band * band).sum(1) + 1
    assert torch.allclose(gain, torch.full_like(gain, JITTER_MAX_GAIN), rtol=1e-5)
    assert torch.equal(keep_jitter(x[:, :2], calm[:, :2], 5), calm[:, :2])  # too short to read a jitter


def test_keep_jitter_over_the_take_gives_its_raw_jitter_back_by_one_gain() -> None:
    g = torch.Generator().manual_seed(3)
    t = torch.arange(600, dtype=torch.float64) / 60
    slow = torch.sin(2 * torch.pi * 0.5 * t)[:, None]
    x = (slow + torch.tensor([0.02, 0.05, 0.10]) * torch.randn(600, 3, generator=g, dtype=torch.float64))[None]
    # the style calms the first control far more than the others: per control that would be undone
    y = binomial_smooth(x, 3) * torch.tensor([0.2, 0.8, 0.8], dtype=torch.float64)
    weights = torch.tensor([2.0, 1.0, 0.5], dtype=torch.float64)  # raw units per normalised unit
    out = keep_jitter(x, y, 5, weights)

    def raw(r: torch.Tensor) -> float:
        return float((_jitter(r) * weights).sum())

    assert raw(y) < 0.7 * raw(x) and abs(raw(out) - raw(x)) < 1e-4 * raw(x)
    fast = y - binomial_smooth(y, 5)
    gain = ((out - y) * fast).sum((0, 1)) / (fast * fast).sum((0, 1))
    assert torch.allclose(out - y, gain * fast, atol=1e-9)
    assert torch.allclose(gain, gain[0].expand(3), rtol=1e-9) and float(gain[0]) > 0  # one gain for every control
    shares = _jitter(out) / _jitter(out).sum()
    assert torch.allclose(shares, _jitter(y) / _jitter(y).sum(), rtol=0.05)  # each control's share the style's
    assert not torch.allclose(_jitter(out), _jitter(x), rtol=0.2)
    still = torch.full_like(x, 0.3)
    assert torch.equal(keep_jitter(still, y, 5, weights), y)  # a still input has no jitter to give back
    with pytest.raises(ValueError, match="jitter_weights .* needs keep_jitter"):
        GeneratorOptions(base="moments", jitter_weights=(1.0,))
    with pytest.raises(ValueError, match="all > 0"):
        GeneratorOptions(base="moments", keep_jitter=5, jitter_weights=(1.0, 0.0))


def test_keep_jitter_reads_the_jitter_after_the_clip_when_given_the_bounds() -> None:
    g = torch.Generator().manual_seed(5)
    t = torch.arange(600, dtype=torch.float64) / 60
    # a control resting at its floor, 0, that the input lifts in bursts with a little noise
    x = (torch.relu(torch.sin(2 * torch.pi * 0.4 * t)) * 0.5 + 0.02 * torch.rand(600, generator=g,
                                                                               dtype=torch.float64))[None, :, None]
    y = binomial_smooth(x, 3) * 0.8 - 0.01  # a calmer transfer that sits a little lower
    low, high = torch.zeros(1, dtype=torch.float64), torch.ones(1, dtype=torch.float64)

    def clipped_jitter(r: torch.Tensor) -> float:
        return float(_jitter(clip_to_span(r, x, low, high))[0])

    blind, aware = keep_jitter(x, y, 5), keep_jitter(x, y, 5, bounds=(low, high))
    assert clipped_jitter(blind) < 0.97 * float(_jitter(x)[0])  # the clip takes off what was given back
    assert clipped_jitter(aware) == pytest.approx(float(_jitter(x)[0]), rel=1e-4)


def test_from_take_moves_a_take_from_its_own_moments_to_the_targets() -> None:
    base = MomentBase(3, (2,))
    with torch.no_grad():
        base.mean.copy_(torch.tensor([[0.0, 0.0, 0.0], [-1.0, 2.0, 0.5]]))
        base.sd.copy_(torch.tensor([[1.0, 1.0, 1.0], [0.5, 0.5, 0.5]]))
    g = torch.Generator().manual_seed(4)
    x = torch.randn(1, 600, 3, generator=g, dtype=torch.float64)
    x[..., 0] = x[..., 0] * 0.5 - 3.0  # a take whose level the source style's takes do not share
    x[..., 2] = 0.3 + 0.01 * x[..., 2]  # one that barely moves
    source, target = torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 1.0]])
    plain, own = base(x, source, target)[0], base.from_take(x, source, target)[0]
    assert float(plain[:, 0].mean()) == pytest.approx(-2.5, abs=0.05)  # the statistics keep its distance
    assert torch.allclose(own[:, :2].mean(0), torch.tensor([-1.0, 2.0], dtype=torch.float64), atol=1e-9)
    assert torch.allclose(own[:, :2].std(0, correction=0), torch.tensor([0.5, 0.5], dtype=torch.float64), rtol=1e-9)
    assert torch.allclose(own[:, :2], (x[0, :, :2] - x[0, :, :2].mean(0)) / x[0, :, :2].std(0, correction=0) * 0.5
                          + torch.tensor([-1.0, 2.0], dtype=torch.float64), atol=1e-9)  # affine in the take
    # the still control's spread counts as a quarter of the larger style's: a gain of 0.5 / 0.25, not 50
    gain = float(own[:, 2].std(correction=0) / x[0, :, 2].std(correction=0))
    assert gain == pytest.approx(0.5 / 0.25, rel=1e-6)


def test_speech_from_take_acts_on_the_speech_controls_at_transfer_time_only(data, tmp_path):
    store = open_dataset(data / "ds")
    names = list(store.control_names)
    g = _trainer(store, tmp_path / "s", ["steps=1", "net.speech_from_take=true"]).nets["generator"]
    plain = _trainer(store, tmp_path / "p", ["steps=1"]).nets["generator"]
    plain.load_state_dict(g.state_dict())
    speech = list(g.options.speech_columns)
    assert {"jawOpen", "mouthFunnel"} <= {names[c] for c in speech} and names.index("mouthSmileLeft") not in speech
    x = torch.as_tensor(np.random.default_rng(2).normal(0, 1, (1, 240, len(names))), dtype=torch.float32)
    code = torch.as_tensor(np.concatenate([one_hot(np.array([[0]]), store.style_axes),
                                           one_hot(np.array([[1]]), store.style_axes)], -1))
    with torch.no_grad():
        assert torch.equal(g.train()(x, code)[0], plain.train()(x, code)[0])  # training is the same
        y, y_plain = g.eval()(x, code)[0], plain.eval()(x, code)[0]
        own = g.base.from_take(x, code[:, :2], code[:, 2:])
    others = [c for c in range(len(names)) if c not in speech]
    lips = set(np.flatnonzero(g.closures.coef.numpy() != 0))
    assert torch.equal(y[..., [c for c in others if c not in lips]], y_plain[..., [c for c in others if c not in lips]])
    assert not torch.allclose(y[..., speech], y_plain[..., speech])
    free = [c for c in speech if c not in lips]  # the closure correction blends the lips' back
    assert torch.allclose(y[..., free], own[..., free], atol=1e-6)


@pytest.mark.parametrize("scope", ["take", "control"])
def test_keep_jitter_acts_at_transfer_time_only(data, tmp_path, scope):
    store = open_dataset(data / "ds")
    g = _trainer(store, tmp_path / "j", ["steps=1", "net.keep_jitter=true",
                                         f"net.jitter_scope={scope}"]).nets["generator"]
    assert g.options.keep_jitter == 5  # at 60 fps
    std = torch.as_tensor(np.asarray(store.std, np.float64), dtype=torch.float32)
    assert (g.jitter_weights is None) == (scope == "control")
    if scope == "take":
        assert torch.equal(g.jitter_weights, std)
    with torch.no_grad():
        torch.nn.init.normal_(g.out.weight, std=0.5)  # a residual, so the output moves as the input does not
    n = len(store.control_names)
    x = torch.as_tensor(np.random.default_rng(1).normal(0, 1, (1, 240, n)), dtype=torch.float32)
    code = torch.as_tensor(np.concatenate([one_hot(np.array([[0]]), store.style_axes),
                                           one_hot(np.array([[1]]), store.style_axes)], -1))
    with torch.no_grad():
        trained = g.train()(x, code)[0]
        transferred = g.eval()(x, code)[0]
    assert not torch.allclose(trained, transferred)
    if scope == "take":  # what changed is the take's jitter in raw units: the input's (closures aside)
        off = abs(float((_jitter(trained) * std).sum() / (_jitter(x) * std).sum()) - 1)
        on = abs(float((_jitter(transferred) * std).sum() / (_jitter(x) * std).sum()) - 1)
        assert on < 0.1 * off
        return
    # what changed is the jitter: in evaluation mode it is the input's, control by control (closures aside)
    off = (_jitter(trained) - _jitter(x)).abs()
    on = (_jitter(transferred) - _jitter(x)).abs()
    assert float(on.median()) < 0.1 * float(off.median())
    with pytest.raises(ValueError, match="keep_jitter is 0 or an odd number"):
        type(g.options)(base="moments", keep_jitter=4)


@pytest.mark.parametrize("mouth", ["net.mouth_still_below=1e-4", "net.mouth_gain_floor=0.5", "net.keep_jitter=true",
                                   "net.speech_from_take=true",
                                   "net.closure_quantile=0.9", "net.closure_quantile=0.9 net.closure_group=speech"])
def test_the_mouths_options_export_with_parity(data, tmp_path, capsys, mouth):
    run = tmp_path / "g"
    assert main(["train", "stargan", "--data", str(data / "ds"), "--run", str(run), *RECIPE, "steps=2",
                 "ckpt.every=2", "net.still_below=1e-3", *mouth.split()]) == 0
    # export-onnx refuses a graph whose outputs differ from the checkpoint's in evaluation mode
    assert main(["export-onnx", str(run / "final.safetensors"), "-o", str(tmp_path / "g.onnx")]) == 0
    # the card says how the model keeps closures, so a transfer through a reference keeps them so too
    from facts.export.backends import open_generator

    closures = open_generator(tmp_path / "g.v1.onnx").closures
    names = list(open_dataset(data / "ds").control_names)
    assert closures["take_quantile"] == (0.9 if "closure_quantile" in mouth else 0.0)
    speech = {"jawOpen", "mouthFunnel", "mouthRollLower"}
    if "closure_group" in mouth:
        assert speech <= set(closures["controls"]) and "mouthSmileLeft" not in closures["controls"]
    else:
        assert closures["controls"] == names
    capsys.readouterr()
    assert main(["info", str(tmp_path / "g.v1.onnx")]) == 0
    line = next(s for s in capsys.readouterr().out.splitlines() if "closed lips:" in s)
    assert ("one share per take, at least 0.9" if "closure_quantile" in mouth else "a share per frame") in line
    assert ("every lip control" in line) != ("closure_group" in mouth)
    from facts.export.model_card import card_from_onnx

    assert card_from_onnx(tmp_path / "g.v1.onnx")["jitter"] == (
        {"band_frames": 5, "scope": "take"} if "keep_jitter" in mouth else None)
    assert main(["info", str(run / "final.safetensors")]) == 0
    line = next(s for s in capsys.readouterr().out.splitlines() if "on a statistical base" in s)
    assert ("the take's jitter kept at transfer (5-frame band)" in line) == ("keep_jitter" in mouth)
    assert ("the speech moved from the take's own moments at transfer" in line) == ("speech_from_take" in mouth)
    assert "closed lips kept" in line
    if "keep_jitter" not in mouth:
        return
    # the key acts at transfer time only: the export can switch it on for a G trained without it
    plain = tmp_path / "plain"
    assert main(["train", "stargan", "--data", str(data / "ds"), "--run", str(plain), *RECIPE, "steps=2",
                 "ckpt.every=2", "net.still_below=1e-3", "gan.ema_decay=0.5"]) == 0  # exports the average
    for out, extra in (("p.onnx", []), ("k.onnx", ["--keep-jitter"]), ("c.onnx", ["--keep-jitter", "control"])):
        assert main(["export-onnx", str(plain / "final.safetensors"), "-o", str(tmp_path / out), *extra]) == 0
    said = capsys.readouterr().out
    assert "jitter kept over the take" in said and "jitter kept per control" in said
    kept, per_control, as_trained = (open_generator(tmp_path / n) for n in ("k.v1.onnx", "c.v1.onnx", "p.v1.onnx"))
    cards = {n: card_from_onnx(tmp_path / f"{n}.v1.onnx") for n in "kcpg"}
    assert cards["k"]["jitter"] == {"band_frames": 5, "scope": "take"} == cards["g"]["jitter"]
    assert cards["c"]["jitter"] == {"band_frames": 5, "scope": "control"} and cards["p"]["jitter"] is None
    assert main(["info", str(tmp_path / "c.v1.onnx")]) == 0
    assert "jitter: each control's kept at the input's (5-frame band)" in capsys.readouterr().out
    # and off for a G trained keeping it: the same weights, the jitter as G makes it
    assert main(["export-onnx", str(run / "final.safetensors"), "-o", str(tmp_path / "o.onnx"), "--keep-jitter",
                 "off"]) == 0
    assert card_from_onnx(tmp_path / "o.v1.onnx")["jitter"] is None
    assert card_from_onnx(tmp_path / "o.v1.onnx")["checkpoint"]["sha256"] == cards["g"]["checkpoint"]["sha256"]
    trained_keeping, off = (open_generator(tmp_path / n) for n in ("g.v1.onnx", "o.v1.onnx"))
    from facts.export.transfer import model_columns

    clip = read_clip(data / "calm0.csv")
    take = clip.values[None, :, model_columns(clip, list(open_dataset(data / "ds").control_names))].astype(np.float32)
    code = np.concatenate([one_hot(np.array([[0]]), open_dataset(data / "ds").style_axes),
                           one_hot(np.array([[1]]), open_dataset(data / "ds").style_axes)], -1).astype(np.float32)
    y_kept, y_plain = kept.run(take, code), as_trained.run(take, code)
    assert not np.allclose(y_kept, y_plain) and not np.allclose(y_kept, per_control.run(take, code))
    assert not np.allclose(trained_keeping.run(take, code), off.run(take, code))
    assert cards["k"]["checkpoint"]["sha256"] == cards["p"]["checkpoint"]["sha256"]  # the same weights
    with pytest.raises(FactsError, match="--keep-jitter applies to a generator"):
        from facts.export.onnx_export import export_onnx
        export_onnx(plain / "final.safetensors", tmp_path / "v.onnx", what="viseme", keep_jitter="take")


def test_still_share_is_one_for_still_controls_and_zero_for_moving_ones() -> None:
    t = torch.arange(240, dtype=torch.float32) / 60
    x = torch.stack([0.01 * torch.sin(2 * torch.pi * t), 1e-5 * torch.sin(t), 3e-4 * torch.sin(t)], -1)[None]
    share = still_share(x, torch.ones(3))[0, 0]
    assert share[0] == 0.0 and share[1] == 1.0 and 0.0 < share[2] < 1.0
    # net.still_below moves the threshold: a control moving by 3e-4 is then still
    wider = still_share(x, torch.ones(3), 1e-3)[0, 0]
    assert wider[1] == 1.0 and wider[2] == 1.0 and 0.0 < wider[0] < 1.0


def test_still_below_must_be_a_positive_spread() -> None:
    with pytest.raises(FactsError, match="net.still_below"):
        load_config(None, ["net.still_below=0"])


def test_it_trains_exports_and_transfers_with_the_takes_own_style(data, tmp_path, capsys):
    run = tmp_path / "g"
    assert main(["train", "stargan", "--data", str(data / "ds"), "--run", str(run), *RECIPE, "steps=6",
                 "ckpt.every=6"]) == 0
    assert main(["export-onnx", str(run / "final.safetensors"), "-o", str(tmp_path / "g.onnx")]) == 0
    take = data / "calm0.csv"
    assert main(["transfer", str(take), "--model", str(tmp_path / "g.v1.onnx"), "--from", "emotion=calm",
                 "--style", "emotion=keen", "-o", str(tmp_path / "keen.csv")]) == 0
    a, b = read_clip(take), read_clip(tmp_path / "keen.csv")
    smile = a.names.index("MouthSmileLeft")  # written as Live Link Face spells it
    assert b.values[:, smile].mean() > a.values[:, smile].mean() + 0.2
    from facts.export.backends import open_generator
    from facts.export.transfer import style_code

    gen = open_generator(tmp_path / "g.v1.onnx")
    with pytest.raises(FactsError, match="reads the take's own style too"):
        style_code(gen, {"emotion": "keen"})
    # brows past every training take's keep their reach through the export, as the statistics keep them
    store = open_dataset(data / "ds")
    brow = list(store.control_names).index("browInnerUp")
    keyed = {control_key(n): i for i, n in enumerate(a.names)}
    x = np.array(a.values[:, [keyed[control_key(c)] for c in store.control_names]], np.float32)
    x[:, brow] += 0.4
    out = gen.run(x[None], style_code(gen, {"emotion": "keen"}, {"emotion": "calm"})[None])[0]
    assert out[:, brow].max() > float(store.max[brow]) + 0.2
    assert main(["export-onnx", str(run / "final.safetensors"), "-o", str(tmp_path / "s.onnx"), "--streaming"]) == 1
    _another_performer_through_a_reference(data, tmp_path, tmp_path / "g.v1.onnx", capsys)
    _evaluated_relative_to_a_reference(data, tmp_path, tmp_path / "g.v1.onnx")


def _evaluated_relative_to_a_reference(data, tmp_path, model) -> None:
    """facts evaluate --takes of a performer whose smile, cheeks and brows sit higher: without their calm take as
    the reference the level judge reads their calm take as keen; with it, as calm, and the model and
    the statistics run relative to their face."""
    import json

    from facts.toolkit.manifest import write_manifest

    lifts = {"mouthSmileLeft": 0.4, "mouthSmileRight": 0.4, "cheekPuff": 0.25, "browInnerUp": 0.2}
    held = [{"take": n, "animation": str(_lifted(data, tmp_path, n, lifts)), "emotion": e}
            for n, e in (("calm4", "calm"), ("keen5", "keen"))]
    manifest = write_manifest(tmp_path / "new-performer.csv", held)
    reference = _lifted(data, tmp_path, "calm0", lifts)
    metrics = {}
    for how, extra in (("plain", []), ("ref", ["--reference", str(reference), "--reference-style", "emotion=calm"])):
        assert main(["evaluate", str(model), str(data / "ds"), "--takes", str(manifest), *extra, "--no-pictures",
                     "-o", str(tmp_path / f"report-{how}")]) == 0
        metrics[how] = json.loads((tmp_path / f"report-{how}" / "metrics.json").read_text())
    assert metrics["plain"]["reference"] is None
    assert metrics["ref"]["reference"]["style"] == {"emotion": "calm"}
    assert metrics["ref"]["judges"]["relative_to_performer"]
    plain, ref = (metrics[k]["captured"]["judged_target"]["levels"] for k in ("plain", "ref"))
    assert ref == 1.0 and plain < 1.0
    assert main(["evaluate", str(model), str(data / "ds"), "--reference", str(reference), "-o",
                 str(tmp_path / "x")]) == 1


def _another_performer_through_a_reference(data, tmp_path, model, capsys) -> None:
    """A performer whose smile and brows sit higher: with --reference G moves every moving control as
    moment matching with that reference does, so its levels follow the performer's own face."""
    stats = tmp_path / "stats.json"
    assert main(["fit-statistics", str(data / "ds"), "-o", str(stats)]) == 0
    lifts = {"browInnerUp": 0.08, "mouthSmileLeft": 0.08, "mouthSmileRight": 0.08}
    raised = {name: _lifted(data, tmp_path, name, lifts) for name in ("calm0", "calm2")}
    common = [str(raised["calm0"]), "--from", "emotion=calm", "--style", "emotion=keen", "--reference",
              str(raised["calm2"]), "--reference-style", "emotion=calm", "--statistics", str(stats)]
    assert main(["transfer", *common, "--model", str(model), "-o", str(tmp_path / "g-ref.csv")]) == 0
    assert main(["transfer", *common, "--method", "moments", "-o", str(tmp_path / "m-ref.csv")]) == 0
    assert main(["transfer", str(raised["calm0"]), "--from", "emotion=calm", "--style", "emotion=keen",
                 "--model", str(model), "-o", str(tmp_path / "g.csv")]) == 0
    g, m, plain = (read_clip(tmp_path / f"{n}.csv") for n in ("g-ref", "m-ref", "g"))
    moving = [g.names.index(n) for n in ("JawOpen", "BrowInnerUp", "MouthSmileLeft")]
    assert np.abs(g.values[:, moving] - m.values[:, moving]).max() < 1e-3
    smile = g.names.index("MouthSmileLeft")
    # with the reference the smile lands at the performer's own calm level plus keen's lift over calm;
    # without it, at the training takes' keen level (cut to their range)
    assert g.values[:, smile].mean() > plain.values[:, smile].mean() + 0.02
    assert main(["transfer", *common[:-2], "--model", str(model), "-o", str(tmp_path / "x.csv")]) == 1
    assert main(["transfer", *common[:5], "--statistics", str(stats), "--model", str(model),
                 "-o", str(tmp_path / "x.csv")]) == 1
    err = capsys.readouterr().err
    assert "--reference with --model needs --statistics" in err
    assert "--statistics with --model is for --reference" in err


def test_options_that_need_the_base_are_refused_without_it(data, tmp_path):
    store = open_dataset(data / "ds")
    for key in ("net.still_only=true", "net.still_only_group=mouth", "net.residual_seconds=0.5", "net.keep_jitter=true",
                "net.jitter_scope=control", "net.speech_from_take=true", "net.mouth_gain_floor=0.5",
                "net.closure_quantile=0.9",
                "net.closure_group=speech"):
        with pytest.raises(FactsError, match=f"{key.split('=')[0]} belongs to a generator on a statistical base"):
            StarGANTrainer(load_config(None, [key, "loss.mouth=none", "steps=1"]), store, tmp_path / "paper", CPU)
    with pytest.raises(FactsError, match="net.mouth_still_below sets where the mouth counts as still"):
        _trainer(store, tmp_path / "m", ["net.still_only=false", "net.mouth_still_below=1e-4", "steps=1"])
    with pytest.raises(FactsError, match="net.jitter_scope='control' says how net.keep_jitter"):
        _trainer(store, tmp_path / "s", ["net.jitter_scope=control", "steps=1"])
    smoother = _trainer(store, tmp_path / "f", ["net.residual_seconds=0.5", "steps=1"]).nets["generator"]
    assert smoother.options.residual_window == 31  # half a second at 60 fps, centred
    assert _trainer(store, tmp_path / "g", ["net.residual_seconds=0", "steps=1"]).nets["generator"] \
        .options.residual_window == 1
    with pytest.raises(FactsError, match="net.closure_quantile sets how net.keep_closures keeps closed lips"):
        _trainer(store, tmp_path / "q", ["net.keep_closures=false", "net.closure_quantile=0.9", "steps=1"])
    speech = _trainer(store, tmp_path / "s", ["net.closure_group=speech", "steps=1"]).nets["generator"]
    names = list(store.control_names)
    assert [names[c] for c in speech.options.closure_columns] == [
        n for n in names if n.startswith(("jaw", "mouthClose", "mouthFunnel", "mouthPucker", "mouthRoll",
                                          "mouthShrug", "mouthUpper", "mouthLower", "tongue"))]
    assert speech.closures is not None and int(speech.closures.blend.sum()) == len(speech.options.closure_columns)
    with pytest.raises(FactsError, match="net.closure_group narrows which controls net.keep_closures blends back"):
        _trainer(store, tmp_path / "t", ["net.keep_closures=false", "net.closure_group=speech", "steps=1"])
    with pytest.raises(FactsError, match="net.closure_group='eyes': none of its controls moves the lips' gap"):
        _trainer(store, tmp_path / "u", ["net.closure_group=eyes", "steps=1"])
    with pytest.raises(FactsError, match="net.still_only_group narrows net.still_only"):
        _trainer(store, tmp_path / "d", ["net.still_only=false", "net.still_only_group=mouth", "steps=1"])
    with pytest.raises(FactsError, match="turn off net.style_to_output"):
        _trainer(store, tmp_path / "b", ["net.style_to_output=true", "steps=1"])


def test_the_export_keeps_closures_its_clamp_would_reopen(data, tmp_path):
    from facts.export.graph import graph_for
    from facts.train.checkpoint import load_checkpoint

    run = tmp_path / "g"
    assert main(["train", "stargan", "--data", str(data / "ds"), "--run", str(run), *RECIPE, "steps=2",
                 "ckpt.every=2"]) == 0
    graph, _ = graph_for(load_checkpoint(run / "final.safetensors"), "generator")
    store = open_dataset(data / "ds")
    names = list(store.control_names)
    gap = lip_gap_model(BlendshapeMesh.load(default_mesh_dir()), names)
    close = int(np.argmin(gap.coefficients))  # the control that closes the lips most
    assert gap.coefficients[close] < 0
    opening = np.flatnonzero(gap.coefficients > 0)  # and the ones that open them, pushed to their bounds
    inner = graph.net

    class PressesPastTheRange(torch.nn.Module):
        """The trained G, lips opened, a closing control pushed far past its range to shut them (the clamp cuts it)."""

        def __init__(self) -> None:
            super().__init__()
            self.inner, self.base, self.closures = inner, inner.base, inner.closures

        def forward(self, x, style, h=None):
            y, h = self.inner(x, style, h)
            y = y.clone()
            y[..., close] = y[..., close] + 1e4
            y[..., opening] = y[..., opening] + torch.as_tensor(0.5 / store.std[opening], dtype=y.dtype)
            return self.closures(x, y), h

    graph.net = PressesPastTheRange()
    x = torch.as_tensor(np.array(store.frames[:240], np.float32))[None]
    code = torch.as_tensor(np.concatenate([one_hot(np.array([[0]]), store.style_axes),
                                           one_hot(np.array([[1]]), store.style_axes)], -1), dtype=torch.float32)
    with torch.no_grad():
        out = graph(x, code)[0].numpy()
    shut = gap.gap(x[0].numpy()) < CLOSED_GAP
    assert shut.sum() > 10
    assert (gap.gap(out)[shut] < CLOSED_GAP).all()
    assert (out <= np.maximum(store.max, x[0].numpy().max(0)) + 1e-5).all()


def test_a_generator_without_a_base_reads_a_performer_relative_to_the_training_face(data, tmp_path):
    """The paper's G through --reference: a performer whose brows sit 0.05 higher than another's (the
    same takes otherwise) gets that performer's transfer, 0.05 higher."""
    run = tmp_path / "g"
    assert main(["train", "stargan", "--data", str(data / "ds"), "--run", str(run), "loss.mouth=none",
                 "net.hidden=16", "net.enc_blocks=0", "net.dec_blocks=1", "batch_size=8", "steps=2", "ckpt.every=2",
                 "val.every=0", "log.every=0", "threads=1"]) == 0
    assert main(["export-onnx", str(run / "final.safetensors"), "-o", str(tmp_path / "g.onnx")]) == 0
    stats = tmp_path / "stats.json"
    assert main(["fit-statistics", str(data / "ds"), "-o", str(stats)]) == 0
    outs = {}
    for lift in (0.0, 0.05):
        files = {name: _lifted(data, tmp_path, name, {"browInnerUp": lift}) for name in ("calm0", "calm2")}
        out = tmp_path / f"out-{lift}.csv"
        assert main(["transfer", str(files["calm0"]), "--model", str(tmp_path / "g.v1.onnx"), "--style", "emotion=keen",
                     "--reference", str(files["calm2"]), "--reference-style", "emotion=calm", "--statistics",
                     str(stats), "-o", str(out)]) == 0
        outs[lift] = read_clip(out)
    brow = outs[0.0].names.index("BrowInnerUp")
    moved = outs[0.05].values - outs[0.0].values
    assert np.allclose(moved[:, brow], 0.05, atol=1e-4)
    assert np.abs(np.delete(moved, brow, axis=1)).max() < 1e-4
