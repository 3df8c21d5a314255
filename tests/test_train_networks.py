"""Networks and the twice-differentiable GRU: shapes at any length, style, skip, streaming."""

from __future__ import annotations

import pytest
import torch

from facts.phonemes.visemes import N_VISEMES
from facts.toolkit import limits
from facts.toolkit.errors import FactsError
from facts.train.gru import GRU, resolve_gp_mode, unrolled_gru
from facts.train.networks import (
    Discriminator,
    Generator,
    GeneratorOptions,
    NetSpec,
    StyleClassifier,
    VisemeClassifier,
    VisemeReader,
    build_network,
    parameter_count,
    split_axes,
)

N, AXES = 7, (3, 2)


def spec(kind: str, **kw) -> NetSpec:
    return NetSpec(kind=kind, n_controls=N, axis_sizes=AXES, hidden=16, enc_blocks=1, dec_blocks=1, **kw)


@pytest.fixture(autouse=True)
def seeded():
    torch.manual_seed(0)


@pytest.mark.parametrize("T", [1, 7, 30, 45])
def test_shapes_at_any_length(T):
    x = torch.randn(2, T, N)
    code = torch.zeros(2, 5)
    code[:, [0, 3]] = 1
    y, h = Generator(spec("generator"))(x, code)
    assert y.shape == (2, T, N) and h.shape == (1, 2, 16)
    critic, logits = Discriminator(spec("discriminator"))(x)
    assert critic.shape == (2,) and logits.shape == (2, 5)
    assert [p.shape[-1] for p in split_axes(logits, AXES)] == [3, 2]
    v, hv = VisemeClassifier(spec("viseme"))(x)
    assert v.shape == (2, T, N_VISEMES) and hv.shape == (1, 2, 16)
    assert StyleClassifier(spec("style"))(x).shape == (2, 5)


def test_wrong_width_is_an_error():
    with pytest.raises(ValueError, match=r"\[batch, time, 7\]"):
        VisemeClassifier(spec("viseme"))(torch.randn(2, 5, N + 1))


def test_style_changes_generator_output():
    g = Generator(spec("generator")).eval()
    x = torch.randn(3, 20, N)
    a, b = torch.zeros(3, 5), torch.zeros(3, 5)
    a[:, [0, 3]] = 1
    b[:, [2, 3]] = 1
    ya, _ = g(x, a)
    yb, _ = g(x, b)
    assert (ya - yb).abs().mean() > 1e-3


def test_generator_skip_connection():
    g = Generator(spec("generator")).eval()
    with torch.no_grad():
        g.out.weight.zero_()
        g.out.bias.zero_()
    x = torch.randn(2, 9, N)
    y, _ = g(x, torch.ones(2, 5))
    torch.testing.assert_close(y, x)


def test_streaming_equals_one_pass():
    g = Generator(spec("generator")).eval()
    x, code = torch.randn(2, 40, N), torch.ones(2, 5)
    whole, h_whole = g(x, code)
    first, h = g(x[:, :13], code)
    second, h2 = g(x[:, 13:], code, h)
    torch.testing.assert_close(torch.cat([first, second], 1), whole, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(h2, h_whole, atol=1e-5, rtol=1e-5)


def test_gru_is_a_plain_nn_gru():
    v = VisemeClassifier(spec("viseme"))
    assert isinstance(v.trunk.gru.rnn, torch.nn.GRU)
    keys = {k.split("rnn.")[-1] for k in v.state_dict() if ".gru." in k}
    assert keys == {"weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0"}


def test_unrolled_gru_matches_nn_gru_forward_and_backward():
    g = GRU(5, 8)
    x = torch.randn(3, 11, 5, requires_grad=True)
    h0 = torch.randn(1, 3, 8)
    y1, h1 = g(x, h0, "native")
    y2, h2 = g(x, h0, "unrolled")
    torch.testing.assert_close(y1, y2, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(h1, h2, atol=1e-6, rtol=1e-5)
    (gx1,) = torch.autograd.grad(y1.square().sum(), x)
    (gx2,) = torch.autograd.grad(y2.square().sum(), x)
    torch.testing.assert_close(gx1, gx2, atol=1e-5, rtol=1e-5)


def test_unrolled_gru_second_derivative_matches_cpu_kernel():
    """The penalty's double backward gives the same weight gradients through either path."""
    d = Discriminator(spec("discriminator", dropout=0.0))
    x = torch.randn(4, 12, N)
    grads = []
    for mode in ("native", "unrolled"):
        d.zero_grad()
        xi = x.clone().requires_grad_(True)
        (gx,) = torch.autograd.grad(d(xi, mode)[0].sum(), xi, create_graph=True)
        gx.square().sum().backward()
        grads.append(d.trunk.gru.rnn.weight_hh_l0.grad.clone())
    assert grads[0].abs().sum() > 0
    torch.testing.assert_close(grads[0], grads[1], atol=1e-5, rtol=1e-4)


def test_unrolled_gru_empty_sequence():
    w = GRU(3, 4).rnn
    y, h = unrolled_gru(torch.zeros(2, 0, 3), None, w.weight_ih_l0, w.weight_hh_l0, w.bias_ih_l0, w.bias_hh_l0)
    assert y.shape == (2, 0, 4) and torch.equal(h, torch.zeros(1, 2, 4))


def test_gp_mode_resolution():
    assert resolve_gp_mode("auto", torch.device("cpu")) == "native"
    assert resolve_gp_mode("auto", torch.device("cuda")) == "unrolled"
    assert resolve_gp_mode("cudnn_off", torch.device("cuda")) == "cudnn_off"
    with pytest.raises(ValueError, match="known"):
        resolve_gp_mode("fast", torch.device("cpu"))


def test_spec_round_trip_and_errors():
    s = spec("generator")
    assert NetSpec.from_json(s.to_json()) == s
    assert s.n_styles == 5
    with pytest.raises(ValueError, match="unknown network hyperparameters"):
        NetSpec.from_json({**s.to_json(), "depth": 3})
    with pytest.raises(ValueError, match="unknown network kind"):
        build_network(NetSpec(kind="critic", n_controls=3))
    with pytest.raises(ValueError, match="dropout"):
        build_network(spec("viseme", dropout=1.0))
    with pytest.raises(ValueError, match="style"):
        build_network(NetSpec(kind="generator", n_controls=3))


_READER = NetSpec(kind="viseme", n_controls=4, hidden=8, enc_blocks=1, dec_blocks=1, viseme_lookahead=1)
_PATH = VisemeReader(spec=_READER, index=(0, 1, 2, 5), scale=(1.0,) * 4, shift=(0.0,) * 4, columns=(0, 1))
_STYLED = {"style_to_output": True}


@pytest.mark.parametrize("kind,options", [
    ("generator", {}), ("discriminator", {}), ("viseme", {}), ("style", {}),
    ("generator", {**_STYLED, "style_scale": True}),
    ("generator", {**_STYLED, "style_combos": True}),
    ("generator", {**_STYLED, "style_scale": True, "style_combos": True, "viseme_path": _PATH}),
    ("generator", {**_STYLED, "style_scale": True, "style_combos": True, "viseme_path": _PATH, "viseme_context": 2,
                   "viseme_map_hidden": 5}),
])
def test_parameter_count_is_what_building_allocates(kind, options):
    s = NetSpec(kind=kind, n_controls=N, axis_sizes=AXES, hidden=16, enc_blocks=2, dec_blocks=1,
                generator=GeneratorOptions(**options))
    assert parameter_count(s) == sum(p.numel() for p in build_network(s).parameters())


def test_a_spec_past_the_size_bound_is_refused_before_building():
    with pytest.raises(FactsError, match=r"hidden 1048576, enc_blocks 1, dec_blocks 1, n_controls 7, axis_sizes "
                                         r"\[3, 2\] makes a network of 1\.1e\+13 parameters"):
        NetSpec(kind="generator", n_controls=N, axis_sizes=AXES, hidden=2**20, enc_blocks=1, dec_blocks=1)
    with pytest.raises(FactsError, match=f"more than the {limits.MAX_NETWORK_BLOCKS} facts builds"):
        NetSpec(kind="viseme", n_controls=N, hidden=1, enc_blocks=limits.MAX_NETWORK_BLOCKS)
    assert parameter_count(NetSpec(kind="viseme", n_controls=N, hidden=2048)) < limits.MAX_NETWORK_PARAMETERS
