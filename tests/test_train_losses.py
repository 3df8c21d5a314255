"""Losses: exact values on known cases, finiteness, and that minimising them moves the right way."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st

from facts.train.config import load_config
from facts.train.losses import (
    LossWeights,
    cosine_mouth_loss,
    cycle_loss,
    discriminator_loss,
    generator_loss,
    generator_terms,
    gradient_penalty,
    loss_weights,
    mouth_loss,
    sample_target_styles,
    soft_cross_entropy,
    style_accuracy,
    style_cross_entropy,
    viseme_preserving_loss,
)
from facts.train.networks import NetSpec, VisemeClassifier

AXES = (3, 2)


@pytest.fixture(autouse=True)
def seeded():
    """Seeded, on one thread (tiny tensors run fastest so and do not fight other tests)."""
    torch.manual_seed(0)
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_soft_cross_entropy_equals_hard_for_one_hot():
    logits = torch.randn(2, 5, 16)
    labels = torch.randint(16, (2, 5))
    soft = soft_cross_entropy(logits, F.one_hot(labels, 16).float())
    torch.testing.assert_close(soft, F.cross_entropy(logits.reshape(-1, 16), labels.reshape(-1)))


def test_soft_cross_entropy_mask_and_weights():
    logits = torch.randn(3, 4, 16)
    targets = F.softmax(torch.randn(3, 4, 16), -1)
    mask = torch.tensor([True, False, True])
    masked = soft_cross_entropy(logits, targets, mask=mask)
    kept = soft_cross_entropy(logits[mask], targets[mask])
    torch.testing.assert_close(masked, kept)
    assert soft_cross_entropy(logits, targets, mask=torch.zeros(3, dtype=torch.bool)) == 0
    w = torch.ones(16)
    w[1] = 5.0
    assert soft_cross_entropy(logits, targets, w) > soft_cross_entropy(logits, targets)


def test_style_cross_entropy_and_accuracy():
    styles = torch.tensor([[0, 1], [2, 0]])
    perfect = torch.full((2, 5), -20.0)
    perfect[0, [0, 4]] = 20.0
    perfect[1, [2, 3]] = 20.0
    assert style_cross_entropy(perfect, styles, AXES) < 1e-6
    assert torch.equal(style_accuracy(perfect, styles, AXES), torch.ones(2))
    uniform = torch.zeros(2, 5)
    expected = (torch.log(torch.tensor(3.0)) + torch.log(torch.tensor(2.0))) / 2
    torch.testing.assert_close(style_cross_entropy(uniform, styles, AXES), expected)


def test_gradient_penalty_of_a_linear_critic_is_exact():
    w = torch.randn(6, 4)
    critic = lambda x: (x * w).sum(dim=(1, 2))  # noqa: E731
    gp = gradient_penalty(critic, torch.randn(5, 6, 4), torch.randn(5, 6, 4))
    torch.testing.assert_close(gp, (w.norm() - 1.0) ** 2)


def test_gradient_penalty_is_fp32_under_autocast():
    w = torch.randn(6, 4)
    critic = lambda x: (x * w).sum(dim=(1, 2))  # noqa: E731
    with torch.autocast("cpu", dtype=torch.bfloat16):
        gp = gradient_penalty(critic, torch.randn(5, 6, 4), torch.randn(5, 6, 4))
    assert gp.dtype == torch.float32
    torch.testing.assert_close(gp, (w.norm() - 1.0) ** 2)


def test_discriminator_and_generator_losses_combine_parts():
    w = LossWeights(cls=2.0, cyc=3.0, gp=4.0, mouth=5.0)
    real = (torch.tensor([1.0, 3.0]), torch.zeros(2, 5))
    styles = torch.tensor([[0, 1], [2, 0]])
    total, parts = discriminator_loss(real, torch.tensor([0.0, 1.0]), styles, AXES, torch.tensor(0.5), w)
    assert parts["d_adv"] == pytest.approx(0.5 - 2.0)
    torch.testing.assert_close(total, parts["d_adv"] + 4.0 * 0.5 + 2.0 * parts["d_cls"])
    x = torch.zeros(2, 3, 4)
    total, parts = generator_loss((torch.tensor([1.0, 2.0]), torch.zeros(2, 5)), styles, AXES,
                                  x, x + 1.0, torch.tensor(0.25), w)
    assert parts["g_adv"] == pytest.approx(-1.5) and parts["g_cyc"] == pytest.approx(1.0)
    torch.testing.assert_close(total, parts["g_adv"] + 2.0 * parts["g_cls"] + 3.0 + 5.0 * 0.25)


def test_every_weight_of_the_objective_comes_from_loss_weights():
    cfg = load_config(None, ["loss.lambda_cls=2", "loss.lambda_cyc=3", "loss.lambda_gp=4", "loss.lambda_mouth=5",
                             "loss.lambda_id=6", "loss.lambda_src=7", "loss.lambda_motion=8", "loss.lambda_closure=9"])
    w = loss_weights(cfg.loss)
    assert w == LossWeights(cls=2.0, cyc=3.0, gp=4.0, mouth=5.0, ident=6.0, src=7.0, motion=8.0, closure=9.0)
    assert loss_weights(load_config().loss) == LossWeights()
    styles, x = torch.tensor([[0, 1], [2, 0]]), torch.zeros(2, 3, 4)
    more = [("src", torch.tensor(0.5)), ("motion", torch.tensor(0.25)), ("closure", torch.tensor(2.0))]
    terms, parts = generator_terms((torch.tensor([1.0, 2.0]), torch.zeros(2, 5)), styles, AXES, x, x + 1.0,
                                   torch.tensor(0.25), w, x + 0.5, iter(more))
    assert list(terms) == ["adv", "cls", "cyc", "mouth", "id", "src", "motion", "closure"]
    expected = {"cyc": 3.0 * 1.0, "mouth": 5.0 * 0.25, "id": 6.0 * 0.5, "src": 7.0 * 0.5, "motion": 8.0 * 0.25,
                "closure": 9.0 * 2.0}
    for name, value in expected.items():
        assert float(terms[name]) == pytest.approx(value), name
    assert float(parts["g_src"]) == 0.5 and float(parts["g_closure"]) == 2.0


def test_cycle_loss_is_l2():
    x = torch.zeros(1, 2, 2)
    assert cycle_loss(x, x + 2.0) == pytest.approx(4.0)


def test_minimising_the_viseme_loss_pulls_fake_toward_real_visemes():
    v = VisemeClassifier(NetSpec("viseme", n_controls=5, hidden=16, enc_blocks=1, dec_blocks=1, dropout=0.0)).eval()
    for p in v.parameters():
        p.requires_grad_(False)
    x = torch.randn(4, 20, 5)
    fake = torch.randn(4, 20, 5, requires_grad=True)
    opt = torch.optim.Adam([fake], lr=0.05)
    with torch.no_grad():
        real_top = v(x)[0].argmax(-1)
        start = (v(fake)[0].argmax(-1) == real_top).float().mean()
    losses = []
    for _ in range(60):
        loss = mouth_loss("viseme", x, fake, viseme_net=v)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    with torch.no_grad():
        end = (v(fake)[0].argmax(-1) == real_top).float().mean()
    assert all(torch.isfinite(torch.tensor(losses)))
    assert losses[-1] < losses[0] and end > start


def test_viseme_loss_targets_are_detached():
    real = torch.randn(2, 3, 16, requires_grad=True)
    fake = torch.randn(2, 3, 16, requires_grad=True)
    viseme_preserving_loss(real, fake).backward()
    assert real.grad is None and fake.grad is not None


def test_cosine_mouth_loss():
    x = torch.randn(2, 5, 6)
    mean, std = torch.zeros(6), torch.ones(6)
    assert cosine_mouth_loss(x, x, [0, 2], mean, std) < 1e-6
    assert cosine_mouth_loss(x, -x, [0, 2], mean, std) == pytest.approx(2.0, abs=1e-5)
    changed = x.clone()
    changed[..., 1] += 5.0  # not a mouth control
    assert cosine_mouth_loss(x, changed, [0, 2], mean, std) < 1e-6
    assert mouth_loss("none", x, changed) == 0
    with pytest.raises(ValueError, match="unknown mouth loss"):
        mouth_loss("l1", x, x)
    with pytest.raises(ValueError, match="viseme classifier"):
        mouth_loss("viseme", x, x)


def test_target_mode_one_changes_exactly_one_axis():
    styles = torch.randint(0, 2, (200, 2))
    out = sample_target_styles(styles, AXES, [0, 1], "one", torch.Generator().manual_seed(1))
    assert torch.equal((out != styles).sum(1), torch.ones(200, dtype=torch.long))
    assert (out[:, 0] < 3).all() and (out[:, 1] < 2).all()
    assert (out[:, 0] != styles[:, 0]).any() and (out[:, 1] != styles[:, 1]).any()
    only_first = sample_target_styles(styles, AXES, [0], "one")
    assert torch.equal(only_first[:, 1], styles[:, 1]) and (only_first[:, 0] != styles[:, 0]).all()
    with pytest.raises(ValueError, match="target mode"):
        sample_target_styles(styles, AXES, [0], "some")


@settings(max_examples=40, deadline=None)
@given(sizes=st.lists(st.integers(1, 4), min_size=1, max_size=3), seed=st.integers(0, 2**31 - 1),
       mode=st.sampled_from(["one", "all"]))
def test_targets_stay_in_range_and_keep_unlisted_axes(sizes, seed, mode):
    g = torch.Generator().manual_seed(seed)
    styles = torch.stack([torch.randint(n, (16,), generator=g) for n in sizes], 1)
    change = list(range(0, len(sizes), 2))
    out = sample_target_styles(styles, tuple(sizes), change, mode, g)
    for a, n in enumerate(sizes):
        assert ((out[:, a] >= 0) & (out[:, a] < n)).all()
        if a not in change or n == 1:
            assert torch.equal(out[:, a], styles[:, a])


def test_critic_training_separates_real_from_fake():
    from facts.train.networks import Discriminator

    d = Discriminator(NetSpec("discriminator", n_controls=4, axis_sizes=AXES, hidden=16, enc_blocks=1,
                              dec_blocks=1, dropout=0.0))
    opt = torch.optim.Adam(d.parameters(), lr=1e-3, betas=(0.5, 0.999))
    real, fake = torch.randn(16, 10, 4) + 1.0, torch.randn(16, 10, 4)
    styles = torch.stack([torch.randint(3, (16,)), torch.randint(2, (16,))], 1)
    gaps = []
    for _ in range(30):
        d_real = d(real)
        gp = gradient_penalty(lambda z: d(z)[0], real, fake)
        loss, parts = discriminator_loss(d_real, d(fake)[0], styles, AXES, gp, LossWeights())
        opt.zero_grad()
        loss.backward()
        opt.step()
        gaps.append(float(parts["wasserstein"]))
    assert gaps[-1] > gaps[0] + 0.1
