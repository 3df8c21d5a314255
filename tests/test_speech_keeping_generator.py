"""The generator options that keep a take's speech: ``net.source_pool = "sequence"`` (one
source-style estimate per take, so G's shift and gain are constant over a take and the speech's
motion passes through an affine map) and ``net.affine_group`` (controls the trunk's residual
does not reach)."""

from __future__ import annotations

import pytest
import torch
from test_train_trainer import CPU, TINY, write_synthetic_store

from facts.datasets.store import open_dataset
from facts.export.onnx_export import export_onnx
from facts.toolkit.errors import FactsError
from facts.train.config import ConfigError, load_config
from facts.train.networks import Generator, GeneratorOptions, NetSpec
from facts.train.train_stargan import StarGANTrainer

N, AXES = 5, (3,)


def _generator(pool: str, seed: int = 0) -> Generator:
    torch.manual_seed(seed)
    spec = NetSpec(kind="generator", n_controls=N, axis_sizes=AXES, hidden=16, enc_blocks=1, dec_blocks=1,
                   dropout=0.0, generator=GeneratorOptions(style_to_output=True, style_scale=True, source_pool=pool))
    g = Generator(spec).eval()
    with torch.no_grad():
        g.out.weight.zero_()  # no trunk residual: what is left is the per-label shift and gain
        g.out.bias.zero_()
        g.style_shift.weight.normal_()
        g.style_log_gain.weight.normal_(std=0.3)
        g.recognise.weight.normal_(std=2.0)  # a recognition that changes its mind from frame to frame
    return g


def _corr(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(torch.corrcoef(torch.stack([a, b]))[0, 1])


def test_pooled_source_maps_each_control_affinely_over_the_whole_take():
    x = torch.randn(1, 200, N).cumsum(1) * 0.1
    code = torch.tensor([[0.0, 0.0, 1.0]])
    with torch.no_grad():
        pooled = _generator("sequence")(x, code)[0][0]
        per_frame = _generator("frame")(x, code)[0][0]
    for c in range(N):
        assert _corr(x[0, :, c], pooled[:, c]) == pytest.approx(1.0, abs=1e-5)
    # the same weights with per-frame recognition wobble with the frame's own estimate
    assert min(abs(_corr(x[0, :, c], per_frame[:, c])) for c in range(N)) < 0.99


def test_a_pooled_source_needs_style_to_output_and_unknown_pools_are_refused():
    with pytest.raises(ValueError, match="source_pool = sequence needs style_to_output"):
        GeneratorOptions(source_pool="sequence")
    with pytest.raises(ValueError, match="unknown source_pool 'take'"):
        GeneratorOptions(style_to_output=True, source_pool="take")
    assert Generator(NetSpec(kind="generator", n_controls=N, axis_sizes=AXES, hidden=8,
                             generator=GeneratorOptions(style_to_output=True, source_pool="sequence"))).source_pool \
        == "sequence"
    with pytest.raises(ConfigError, match="net.source_pool: expected one of frame, sequence"):
        load_config(None, ["net.source_pool=take"])


def test_a_pooled_generator_trains_exports_offline_and_refuses_a_streaming_export(tmp_path):
    store = open_dataset(write_synthetic_store(tmp_path / "ds"))
    cfg = load_config(None, TINY + ["steps=2", "gan.n_critic=1", "val.every=2", "ckpt.every=2", "loss.mouth=none",
                                    "net.style_to_output=true", "net.source_pool=sequence"])
    final = StarGANTrainer(cfg, store, tmp_path / "run", env=CPU).fit()
    assert export_onnx(final, tmp_path / "g.onnx").path.is_file()
    with pytest.raises(FactsError, match="no streaming variant, export it without --streaming"):
        export_onnx(final, tmp_path / "gs.onnx", streaming=True)


def test_affine_columns_get_no_residual_and_keep_their_motion_exactly():
    torch.manual_seed(1)
    spec = NetSpec(kind="generator", n_controls=N, axis_sizes=AXES, hidden=16, enc_blocks=1, dec_blocks=1,
                   dropout=0.0, generator=GeneratorOptions(style_to_output=True, style_scale=True,
                                                           source_pool="sequence", affine_group=(0, 3)))
    g = Generator(spec).eval()
    with torch.no_grad():
        g.out.bias.fill_(0.5)  # a residual that moves every other column
        g.style_shift.weight.normal_()
    x = torch.randn(1, 120, N).cumsum(1) * 0.1
    with torch.no_grad():
        y = g(x, torch.tensor([[1.0, 0.0, 0.0]]))[0][0]
    for c in (0, 3):
        assert _corr(x[0, :, c], y[:, c]) == pytest.approx(1.0, abs=1e-5)
    assert "residual_mask" not in g.state_dict()  # rebuilt from the spec, so checkpoints stay as they were
    with pytest.raises(ValueError, match="affine_group columns"):
        Generator(NetSpec(kind="generator", n_controls=N, axis_sizes=AXES, hidden=8,
                          generator=GeneratorOptions(affine_group=(N,))))


def test_affine_group_names_a_rig_group(tmp_path):
    store = open_dataset(write_synthetic_store(tmp_path / "ds"))
    cfg = load_config(None, TINY + ["steps=1", "loss.mouth=none", "net.affine_group=jaw"])
    trainer = StarGANTrainer(cfg, store, tmp_path / "run", env=CPU)
    assert trainer.nets["generator"].spec.generator.affine_group == (0,)  # jawOpen
    bad = load_config(None, TINY + ["steps=1", "loss.mouth=none", "net.affine_group=tongue"])
    with pytest.raises(FactsError, match="net.affine_group='tongue': no control"):
        StarGANTrainer(bad, store, tmp_path / "run2", env=CPU)


def test_affine_rest_scales_about_the_rest_pose_so_rest_frames_stay_at_rest():
    rest = -1.5  # the normalised value of raw 0
    torch.manual_seed(2)
    spec = NetSpec(kind="generator", n_controls=N, axis_sizes=AXES, hidden=16, enc_blocks=1, dec_blocks=1,
                   dropout=0.0, generator=GeneratorOptions(style_to_output=True, style_scale=True,
                                                           source_pool="sequence", affine_group=(1,),
                                                           affine_pivot=(rest,)))
    g = Generator(spec).eval()
    with torch.no_grad():
        g.style_shift.weight.normal_(std=2.0)  # a shift the rest-pivoted column must not take
        g.style_log_gain.weight.normal_(std=0.5)
    x = torch.randn(1, 80, N)
    x[0, ::4, 1] = rest  # every fourth frame at rest (a closed jaw)
    with torch.no_grad():
        y = g(x, torch.tensor([[0.0, 1.0, 0.0]]))[0][0]
    torch.testing.assert_close(y[::4, 1], torch.full((20,), rest))
    ratio = (y[:, 1] - rest) / (x[0, :, 1] - rest)
    moving = (x[0, :, 1] - rest).abs() > 1e-3
    assert float(ratio[moving].std()) < 1e-4 and float(ratio[moving].mean()) > 0  # one gain for the whole take
    with pytest.raises(ValueError, match="affine_pivot needs style_scale"):
        GeneratorOptions(style_to_output=True, affine_group=(1,), affine_pivot=(0.0,))
    with pytest.raises(ValueError, match="1 affine_group columns"):
        GeneratorOptions(style_to_output=True, style_scale=True, affine_group=(1,), affine_pivot=(0.0, 0.0))


@pytest.mark.parametrize("overrides, message", [
    (["net.affine_pivot=rest"], "applies to net.affine_group's controls"),
    (["net.affine_pivot=rest", "net.affine_group=jaw", "net.style_to_output=true"], "needs net.style_to_output and"),
])
def test_affine_pivot_rest_needs_its_group_and_the_gain(tmp_path, overrides, message):
    store = open_dataset(write_synthetic_store(tmp_path / "ds"))
    cfg = load_config(None, TINY + ["steps=1", "loss.mouth=none", *overrides])
    with pytest.raises(FactsError, match=message):
        StarGANTrainer(cfg, store, tmp_path / "run", env=CPU)


def test_affine_pivot_rest_is_raw_zero_of_the_group(tmp_path):
    store = open_dataset(write_synthetic_store(tmp_path / "ds"))
    cfg = load_config(None, TINY + ["steps=1", "loss.mouth=none", "net.style_to_output=true", "net.style_scale=true",
                                    "net.affine_group=jaw", "net.affine_pivot=rest"])
    options = StarGANTrainer(cfg, store, tmp_path / "run", env=CPU).nets["generator"].spec.generator
    assert options.affine_group == (0,) and options.affine_pivot == pytest.approx((-store.mean[0] / store.std[0],))
