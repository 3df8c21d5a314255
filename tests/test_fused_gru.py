"""The fused GRU (facts.train.fused_gru) against nn.GRU: values, gradients, second derivatives,
bf16 autocast, and which passes use it."""

import pytest
import torch

from facts.train.fused_gru import fused_gru
from facts.train.gru import GRU, set_gru_kernel
from facts.train.networks import Discriminator, NetSpec


def _rnn(i: int = 5, h: int = 6) -> tuple[torch.nn.GRU, list[torch.Tensor]]:
    torch.manual_seed(0)
    rnn = torch.nn.GRU(i, h, batch_first=True).double()
    return rnn, [rnn.weight_ih_l0, rnn.weight_hh_l0, rnn.bias_ih_l0, rnn.bias_hh_l0]


@pytest.mark.parametrize("with_h0", [False, True])
def test_values_and_gradients_equal_nn_gru(with_h0):
    rnn, params = _rnn()
    x = torch.randn(4, 7, 5, dtype=torch.double, requires_grad=True)
    h0 = torch.randn(1, 4, 6, dtype=torch.double, requires_grad=True) if with_h0 else None
    y_ref, hn_ref = rnn(x, h0)
    y, hn = fused_gru(x, h0, *params)
    torch.testing.assert_close(y, y_ref, rtol=0, atol=1e-14)
    torch.testing.assert_close(hn, hn_ref, rtol=0, atol=1e-14)
    gy, gh = torch.randn_like(y), torch.randn_like(hn)
    wrt = [x, *([h0] if with_h0 else []), *params]
    ref = torch.autograd.grad((y_ref * gy).sum() + (hn_ref * gh).sum(), wrt)
    got = torch.autograd.grad((y * gy).sum() + (hn * gh).sum(), wrt)
    for a, b in zip(got, ref):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-13)


def test_first_and_second_derivatives_pass_gradcheck():
    _, params = _rnn(3, 4)
    x = torch.randn(2, 5, 3, dtype=torch.double, requires_grad=True)
    h0 = torch.randn(1, 2, 4, dtype=torch.double, requires_grad=True)
    assert torch.autograd.gradcheck(lambda *a: fused_gru(*a), (x, h0, *params))
    assert torch.autograd.gradgradcheck(lambda *a: fused_gru(*a)[0], (x, h0, *params))


def test_penalty_through_the_fused_gru_equals_nn_gru():
    rnn, params = _rnn()
    x = torch.randn(4, 7, 5, dtype=torch.double, requires_grad=True)

    def penalty(run):
        (g,) = torch.autograd.grad(run(x)[0].sum(), x, create_graph=True)
        return ((g.flatten(1).norm(dim=1) - 1) ** 2).mean()

    ref, got = penalty(rnn), penalty(lambda z: fused_gru(z, None, *params))
    torch.testing.assert_close(got, ref, rtol=0, atol=1e-14)
    for a, b in zip(torch.autograd.grad(got, params), torch.autograd.grad(ref, params)):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-13)


def test_bf16_autocast_stays_close_to_fp32():
    torch.manual_seed(1)
    rnn = torch.nn.GRU(16, 32, batch_first=True)
    params = [rnn.weight_ih_l0, rnn.weight_hh_l0, rnn.bias_ih_l0, rnn.bias_hh_l0]
    x = torch.randn(8, 30, 16, requires_grad=True)
    y_ref, _ = rnn(x)
    (g_ref,) = torch.autograd.grad(y_ref.sum(), rnn.weight_hh_l0)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y, _ = fused_gru(x, None, *params)
    assert y.dtype == torch.bfloat16
    (g,) = torch.autograd.grad(y.float().sum(), rnn.weight_hh_l0)
    assert g.dtype == torch.float32
    assert (y.float() - y_ref).abs().max() < 0.05
    assert (g - g_ref).norm() < 0.05 * g_ref.norm()


def test_the_layer_picks_fused_for_training_and_nn_gru_for_inference(monkeypatch):
    calls = []
    monkeypatch.setattr("facts.train.gru.fused_gru", lambda *a: calls.append(1) or fused_gru(*a))
    layer = GRU(4, 5, kernel="fused").train()
    x = torch.randn(2, 3, 4)
    layer(x)
    assert calls == [1]
    layer(x, None, "native")  # a penalty mode asks for nn.GRU
    layer.eval()
    with torch.no_grad():
        layer(x)
    set_gru_kernel(layer.train(), "native")
    layer(x)
    assert calls == [1]
    with pytest.raises(ValueError, match="unknown GRU kernel"):
        set_gru_kernel(layer, "cudnn")


def test_discriminator_gradients_equal_with_either_kernel():
    torch.manual_seed(0)
    spec = NetSpec("discriminator", 6, (3,), hidden=8, dropout=0.0)
    fused, native = Discriminator(spec).double().train(), Discriminator(spec).double().train()
    native.load_state_dict(fused.state_dict())
    set_gru_kernel(fused, "fused")
    x = torch.randn(3, 9, 6, dtype=torch.double)
    for net in (fused, native):
        critic, logits = net(x)
        (critic.sum() + logits.square().sum()).backward()
    for (name, a), b in zip(fused.named_parameters(), native.parameters()):
        torch.testing.assert_close(a.grad, b.grad, rtol=0, atol=1e-12, msg=name)
