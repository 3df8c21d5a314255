"""Style statistics, spectral shaping, closure keeping, the statistical transfer methods and transfers
relative to a performer's reference take."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from facts.devkit.signals import ar_noise
from facts.statistics.closure import CLOSED_GAP, ROOM, ClosureKeeping, LipGapModel, keep_closures, take_share
from facts.statistics.fit import StyleStatistics, read_statistics, write_statistics
from facts.statistics.methods import transfer_by_statistics
from facts.statistics.performer import Performer, on_performer, performer_offset
from facts.statistics.spectra import SpectrumSums, segment_length, shaping_gain, zero_phase_filter
from facts.toolkit.errors import FactsError, FormatError, SchemaVersionError

FPS = 60.0


def two_styles(seed: int = 0) -> tuple[StyleStatistics, dict[str, np.ndarray]]:
    """A 'calm' style (slow, low, small) and a 'lively' one (quick, higher, larger), 3 controls."""
    rng = np.random.default_rng(seed)
    takes = {}
    for name, keep, level, size in (("calm", 0.98, 0.2, 0.03), ("lively", 0.3, 0.4, 0.06)):
        x = ar_noise(rng, 1800, 3, keep)
        takes[name] = level + size * x
    stats = StyleStatistics.fit([((0,), takes["calm"]), ((1,), takes["lively"])], ("a", "b", "c"), "custom", FPS,
                                [("mood", ("calm", "lively"))])
    return stats, takes


def high_share(x: np.ndarray) -> float:
    """Share of a signal's power above 3 Hz (60 fps)."""
    p = np.abs(np.fft.rfft(x - x.mean(0), axis=0)) ** 2
    f = np.fft.rfftfreq(len(x), 1 / FPS)
    return float(p[f > 3].sum() / p.sum())


def test_segment_length_is_about_four_seconds() -> None:
    assert segment_length(60) == 256
    assert segment_length(30) == 128
    assert segment_length(25) == 128
    with pytest.raises(ValueError):
        segment_length(0)


def test_mean_spectrum_peaks_at_a_sine() -> None:
    t = np.arange(1200) / FPS
    sums = SpectrumSums(1, 256)
    sums.add(np.sin(2 * np.pi * 5.0 * t)[:, None])
    spectrum = sums.mean()[:, 0]
    assert abs(np.argmax(spectrum) * FPS / 256 - 5.0) < FPS / 256


@settings(max_examples=30, deadline=None)
@given(frames=st.integers(3, 400), width=st.integers(1, 4), seed=st.integers(0, 2**16))
def test_a_unit_gain_filter_gives_the_motion_back(frames: int, width: int, seed: int) -> None:
    x = np.random.default_rng(seed).standard_normal((frames, width))
    y = zero_phase_filter(x, np.ones((129, width)))
    assert np.allclose(y, x - x.mean(0), atol=1e-9)


def test_the_filter_adds_no_delay() -> None:
    x = np.zeros((301, 1))
    x[150] = 1.0
    low = np.linspace(1.0, 0.25, 129)[:, None]
    y = zero_phase_filter(x, low)[:, 0]
    assert int(np.argmax(y)) == 150
    assert np.allclose(y[150 - 20 : 150], y[151 : 171][::-1], atol=1e-9)


def test_shaping_gain_keeps_the_source_power() -> None:
    stats, _ = two_styles()
    calm, lively = stats.moments({0: 0}), stats.moments({0: 1})
    g = shaping_gain(calm.spectrum, lively.spectrum)
    assert np.allclose((calm.spectrum * g**2)[1:].sum(0), calm.spectrum[1:].sum(0), rtol=0.02)
    assert g[-1].min() > 2.0 and g[2].max() < 0.7  # the quick style's power lies high


def test_moment_matching_gives_the_target_moments() -> None:
    stats, takes = two_styles()
    y = transfer_by_statistics(takes["calm"], stats, {"mood": "calm"}, {"mood": "lively"}, "moments")
    lively = stats.moments({0: 1})
    assert np.allclose(y.mean(0), lively.mean, atol=2e-3)  # a few frames clipped to the training range
    assert np.allclose(y.std(0), lively.sd, rtol=2e-2)


def test_the_offset_adds_the_mean_difference() -> None:
    stats, takes = two_styles()
    x = takes["calm"][:300]
    y = transfer_by_statistics(x, stats, {"mood": "calm"}, {"mood": "lively"}, "offset")
    delta = stats.moments({0: 1}).mean - stats.moments({0: 0}).mean
    assert np.allclose(y, np.clip(x + delta, None, stats.high), atol=1e-5)


def test_spectral_matching_moves_how_the_face_moves() -> None:
    stats, takes = two_styles()
    x = takes["calm"]
    moments = transfer_by_statistics(x, stats, {"mood": "calm"}, {"mood": "lively"}, "moments")
    spectral = transfer_by_statistics(x, stats, {"mood": "calm"}, {"mood": "lively"}, "spectral")
    # moment matching rescales: the quick style's high frequencies stay missing; spectral matching adds them
    assert high_share(moments) < 0.5 * high_share(takes["lively"])
    assert high_share(spectral) > 2 * high_share(moments)
    assert np.allclose(spectral.std(0), stats.moments({0: 1}).sd, rtol=0.25)


def test_strength_blends_and_the_own_style_is_the_input() -> None:
    stats, takes = two_styles()
    x = takes["calm"][:200]
    full = transfer_by_statistics(x, stats, {"mood": "calm"}, {"mood": "lively"}, "moments")
    half = transfer_by_statistics(x, stats, {"mood": "calm"}, {"mood": "lively"}, "moments", strength=0.5)
    assert np.allclose(half, 0.5 * (x + full), atol=1e-5)
    assert np.array_equal(transfer_by_statistics(x, stats, {"mood": "calm"}, {"mood": "calm"}, "spectral"),
                          x.astype(np.float32))


def test_a_reference_moves_a_new_performer_from_their_own_face() -> None:
    stats, takes = two_styles()
    # a performer whose calm face sits 0.05 higher and moves 1.5 times as much as the training one's
    calm0 = stats.moments({0: 0}).mean
    own_calm = calm0 + 0.05 + 1.5 * (takes["calm"] - calm0)
    y = transfer_by_statistics(own_calm, stats, {"mood": "calm"}, {"mood": "lively"}, "moments",
                               reference=own_calm, reference_style={"mood": "calm"})
    lively, calm = stats.moments({0: 1}), stats.moments({0: 0})
    assert np.allclose(y.mean(0), own_calm.mean(0) + lively.mean - calm.mean, atol=1e-4)
    assert np.allclose(y.std(0), own_calm.std(0) * lively.sd / calm.sd, rtol=1e-3)


def test_unknown_styles_and_methods_are_one_line_errors() -> None:
    stats, takes = two_styles()
    with pytest.raises(FactsError, match="no label 'angry'; labels: calm, lively"):
        transfer_by_statistics(takes["calm"], stats, {"mood": "calm"}, {"mood": "angry"}, "moments")
    with pytest.raises(FactsError, match="no style axis 'emotion'"):
        transfer_by_statistics(takes["calm"], stats, {"emotion": "calm"}, {"mood": "calm"}, "moments")
    with pytest.raises(FactsError, match="unknown method 'magic'"):
        transfer_by_statistics(takes["calm"], stats, {"mood": "calm"}, {"mood": "lively"}, "magic")


def _lips() -> LipGapModel:
    # gap = 0.02 * (a - 0.15) + 0.003 - 0.002 * b (metres): a opens the lips (closed under a = 0.15 with b = 0),
    # b presses them, c does nothing
    return LipGapModel(("a", "b", "c"), 0.0, (0.02, -0.002, 0.0), "test face")


def test_closed_lips_stay_closed_and_open_ones_are_left_alone() -> None:
    lips = _lips()
    t = np.arange(600)
    x = np.stack([np.where((t // 100) % 2 == 0, 0.0, 0.5), np.zeros(600), np.sin(t / 7)], 1)
    y = x + np.array([0.2, 0.0, 0.3])  # a style that opens the mouth everywhere
    kept = keep_closures(x, y, lips.coefficients, lips.offset)
    shut = lips.gap(x) < CLOSED_GAP
    assert (lips.gap(kept)[shut] < CLOSED_GAP).all()
    assert (lips.gap(y)[shut] >= CLOSED_GAP).all()
    far = np.ones(600, bool)
    for edge in np.flatnonzero(np.diff(shut.astype(int))):
        far[max(0, edge - 12) : edge + 12] = False
    assert np.allclose(kept[~shut & far], y[~shut & far])
    assert np.allclose(kept[:, 2], y[:, 2])  # a control that does not move the lips is never touched


def test_the_correction_fades_in_and_out() -> None:
    lips = _lips()
    x = np.zeros((200, 3))
    x[:, 0] = 0.5
    x[90:110, 0] = 0.0  # one closure
    y = x + np.array([0.2, 0.0, 0.0])
    kept = keep_closures(x, y, lips.coefficients, lips.offset)
    steps = np.abs(np.diff(kept[:, 0] - y[:, 0]))
    assert steps.max() < 0.5 * 0.2  # no frame takes the whole correction at once
    assert np.allclose(kept[:80], y[:80]) and np.allclose(kept[120:], y[120:])


@settings(max_examples=60, deadline=None)
@given(st.floats(-2e-4, 2e-3), st.floats(0.0, 0.4))
def test_the_correction_is_continuous_across_the_threshold(above: float, opening: float) -> None:
    # An input gap a hair either side of any point, the 3 mm threshold among them, gives nearly the
    # same output: float32 and float64 runs of one model must not differ by a whole correction.
    lips = _lips()
    a = 0.15 + (above - 1e-9) / 0.02  # input gap CLOSED_GAP + above - 1e-9
    x = np.full((9, 3), 0.0)
    x[:, 0] = a
    y = x + np.array([opening, 0.0, 0.0])
    nudged = x.copy()
    nudged[4, 0] += 2e-9 / 0.02  # the middle frame's gap moved by 2e-9 m
    out, out_nudged = keep_closures(x, y, lips.coefficients, lips.offset), keep_closures(
        nudged, y, lips.coefficients, lips.offset)
    assert np.abs(out - out_nudged).max() < 1e-4
    if above < -ROOM:  # closed input lips stay closed (within ROOM / 4 of the input's gap at worst)
        assert (lips.gap(out) < CLOSED_GAP).all()


def test_closure_keeping_is_the_same_in_torch_with_a_gradient_for_the_output() -> None:
    lips = _lips()
    rng = np.random.default_rng(1)
    x = np.abs(rng.normal(0, 0.05, (2, 80, 3)))
    y = x + np.array([0.15, 0.0, 0.0])
    expected = keep_closures(x, y, lips.coefficients, lips.offset)
    yt = torch.tensor(y, requires_grad=True)
    out = keep_closures(torch.tensor(x), yt, torch.tensor(lips.coefficients), lips.offset)
    assert np.allclose(out.detach().numpy(), expected)
    out.sum().backward()
    assert yt.grad is not None and torch.isfinite(yt.grad).all()


@pytest.mark.parametrize("quantile", [0.5, 0.9, 1.0])
def test_one_share_for_the_take_keeps_each_control_affine_and_a_quantile_of_the_closures(quantile) -> None:
    lips = _lips()
    rng = np.random.default_rng(2)
    t = np.arange(900)
    # closures of varying depth: how far each must be pulled back differs from one to the next
    a = np.where((t // 60) % 2 == 0, 0.5, 0.12 * rng.uniform(0, 1, 15).repeat(60))
    x = np.stack([a + 0.005 * np.sin(t / 3), np.zeros(900), np.sin(t / 7)], 1)
    y = x * np.array([1.3, 1.0, 1.0]) + np.array([0.1, 0.0, 0.3])  # an affine transfer that opens the mouth
    kept = keep_closures(x, y, lips.coefficients, lips.offset, take_quantile=quantile)
    per_frame = keep_closures(x, y, lips.coefficients, lips.offset)
    shut = lips.gap(x) < CLOSED_GAP
    share_kept = (lips.gap(kept)[shut] < CLOSED_GAP).mean()
    assert share_kept >= quantile - 1e-9
    assert quantile > 0.5 or share_kept < 1.0  # a share that closes half of them leaves some open
    # one share on every frame: the opening control stays an exact affine function of the input (a
    # share per frame is not one: over the closed frames it follows each closure's own depth)
    assert np.corrcoef(x[:, 0], kept[:, 0])[0, 1] > 1 - 1e-9
    assert np.corrcoef(x[shut, 0], kept[shut, 0])[0, 1] > 1 - 1e-9
    assert np.corrcoef(x[shut, 0], per_frame[shut, 0])[0, 1] < 0.9
    assert np.allclose(kept[:, 2], y[:, 2])
    t_out = keep_closures(torch.tensor(x[None]), torch.tensor(y[None]), torch.tensor(lips.coefficients),
                          lips.offset, take_quantile=quantile)
    assert np.allclose(t_out[0].numpy(), kept)
    t32 = keep_closures(torch.tensor(x[None], dtype=torch.float32), torch.tensor(y[None], dtype=torch.float32),
                        torch.tensor(lips.coefficients, dtype=torch.float32), lips.offset, take_quantile=quantile)
    assert np.allclose(t32[0].numpy(), kept, atol=1e-5)  # the rank is the same in float32 (the export's)
    open_only = x.copy()
    open_only[:, 0] = 0.5  # no closed frame: nothing to keep
    assert np.allclose(keep_closures(open_only, open_only + 0.1, lips.coefficients, lips.offset, take_quantile=0.9),
                       open_only + 0.1)
    with pytest.raises(FactsError, match="take_quantile must be in"):
        keep_closures(x, y, lips.coefficients, lips.offset, take_quantile=1.5)


def test_a_blend_mask_leaves_the_other_lip_controls_as_transferred_and_closes_what_they_leave() -> None:
    lips = _lips()
    t = np.arange(600)
    x = np.stack([np.where((t // 100) % 2 == 0, 0.0, 0.5), np.zeros(600), np.sin(t / 7)], 1)
    # the transfer opens the lips (a) and relaxes the press (b), which opens them a little more
    y = x + np.array([0.2, -0.5, 0.3])
    only_a = np.array([True, False, False])
    for quantile in (0.0, 0.9):
        kept = keep_closures(x, y, lips.coefficients, lips.offset, take_quantile=quantile, blend=only_a)
        assert np.array_equal(kept[:, 1:], y[:, 1:])  # b and c as transferred
        shut = lips.gap(x) < CLOSED_GAP
        assert (lips.gap(kept)[shut] < CLOSED_GAP).mean() >= max(quantile, 0.99)  # b's opening closed by a
        everything = keep_closures(x, y, lips.coefficients, lips.offset, take_quantile=quantile)
        assert not np.allclose(everything[:, 1], y[:, 1])  # without the mask b is blended back too
    # a press that opens the lips beyond what the blended control can give back: the share stops at 1
    wide = x + np.array([0.2, -5.0, 0.0])
    kept = keep_closures(x, wide, lips.coefficients, lips.offset, blend=only_a)
    assert np.allclose(kept[shut, 0], x[shut, 0]) and (lips.gap(kept)[shut] >= CLOSED_GAP).all()
    t_out = keep_closures(torch.tensor(x), torch.tensor(y), torch.tensor(lips.coefficients), lips.offset,
                          blend=torch.tensor(only_a))
    assert np.allclose(t_out.numpy(), keep_closures(x, y, lips.coefficients, lips.offset, blend=only_a))
    with pytest.raises(FactsError, match="a blend mask of"):
        keep_closures(x, y, lips.coefficients, lips.offset, blend=only_a[:2])


def test_the_take_share_is_the_nearest_rank_in_float32_too() -> None:
    share = torch.arange(1, 51, dtype=torch.float32)[None] / 100  # 50 closed frames needing 0.01 .. 0.50
    closed = torch.ones_like(share, dtype=torch.bool)
    # 0.3 * 50 is 15 (in float32 a hair over it): the 15th smallest share, not the 16th
    assert float(take_share(share, closed, 0.3)[0, 0]) == pytest.approx(0.15)
    assert float(take_share(share, closed, 1.0)[0, 0]) == pytest.approx(0.50)
    assert float(take_share(share, ~closed, 0.9)[0, 0]) == 0.0  # no closed frame: nothing to keep
    assert take_share(share[:, :0], closed[:, :0], 0.9).shape == (1, 0)


def _closing_take() -> tuple[StyleStatistics, StyleStatistics, dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """:func:`two_styles` without and with :func:`_lips`, their takes, a calm take whose lips close every
    two seconds, and its closed frames."""
    plain, takes = two_styles()
    lips = _lips()
    x = takes["calm"].copy()
    x[:, 0] = np.where(np.arange(len(x)) % 120 < 40, 0.1, x[:, 0] + 0.05)
    return plain, plain.with_lip_gap(lips), takes, x, lips.gap(x) < CLOSED_GAP


def test_a_transfer_with_a_lip_model_keeps_closures() -> None:
    _, stats, _, x, shut = _closing_take()
    lips = _lips()
    for method in ("offset", "moments", "spectral"):
        y = transfer_by_statistics(x, stats, {"mood": "calm"}, {"mood": "lively"}, method)
        assert (lips.gap(y)[shut] < CLOSED_GAP).all(), method
        free = transfer_by_statistics(x, stats, {"mood": "calm"}, {"mood": "lively"}, method, closures=False)
        assert (lips.gap(free)[shut] >= CLOSED_GAP).mean() > 0.5, method


def test_the_statistics_file_round_trips_and_refuses_other_versions(tmp_path) -> None:
    stats, takes = two_styles()
    stats = stats.with_lip_gap(_lips())
    path = write_statistics(stats, tmp_path / "s.json")
    back = read_statistics(path)
    x = takes["calm"][:300]
    for method in ("offset", "moments", "spectral"):
        a = transfer_by_statistics(x, stats, {"mood": "calm"}, {"mood": "lively"}, method)
        b = transfer_by_statistics(x, back, {"mood": "calm"}, {"mood": "lively"}, method)
        assert np.allclose(a, b, atol=1e-4)
    d = json.loads(path.read_text())
    d["version"] = 9
    (tmp_path / "v9.json").write_text(json.dumps(d))
    with pytest.raises(SchemaVersionError, match="version 9"):
        read_statistics(tmp_path / "v9.json")
    d["version"] = 1
    d["styles"][0]["sd"] = [-1, 0, 0]
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(FormatError, match=r"styles\[0\].sd\[0\]"):
        read_statistics(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text(json.dumps({"schema": "facts.metrics", "version": 2}))
    with pytest.raises(FormatError, match="not a facts statistics file"):
        read_statistics(tmp_path / "other.json")


CALM, LIVELY = {"mood": "calm"}, {"mood": "lively"}


def _moments(stats):
    return lambda f: transfer_by_statistics(f, stats, CALM, LIVELY, "moments")


def test_through_a_reference_closed_lips_are_kept_the_generators_own_way() -> None:
    """A generator that keeps closures by one share per take on some controls keeps them so through a
    reference too; without saying how, a share per frame over every lip control (the statistics' way)."""
    plain, stats, takes, x, shut = _closing_take()
    lips = _lips()

    def relaxes_the_press(f: np.ndarray) -> np.ndarray:  # a generator on moment matching that also opens b
        return transfer_by_statistics(f, stats, CALM, LIVELY, "moments", closures=False) - np.array([0, 0.3, 0])
    ref = takes["calm"] + np.array([0.02, 0.0, 0.0])
    raw = Performer.of(plain, ref, CALM).run_on_statistics(x, relaxes_the_press, CALM, LIVELY)
    performer = Performer.of(stats, ref, CALM)
    own = ClosureKeeping.from_json({"take_quantile": 0.9, "controls": ["a"]})
    y = performer.run_on_statistics(x, relaxes_the_press, CALM, LIVELY, closures=own)
    per_frame = performer.run_on_statistics(x, relaxes_the_press, CALM, LIVELY)
    assert (lips.gap(raw)[shut] >= CLOSED_GAP).mean() > 0.5  # left alone, the lips open
    assert (lips.gap(y)[shut] < CLOSED_GAP).mean() >= 0.9 and (lips.gap(per_frame)[shut] < CLOSED_GAP).all()
    assert np.allclose(y[:, 1:], raw[:, 1:], atol=1e-6)  # b (and c) as the generator gave them
    assert not np.allclose(per_frame[shut, 1], raw[shut, 1], atol=1e-3)  # the statistics' way blends b back
    one = np.unique(np.round((y[shut, 0] - raw[shut, 0]) / (x[shut, 0] - raw[shut, 0]), 6))
    assert len(one) == 1  # one share for the whole take
    assert ClosureKeeping.from_json(None) is None


def test_the_offset_is_the_references_mean_over_the_training_styles() -> None:
    stats, takes = two_styles()
    ref = takes["calm"] + np.array([0.05, -0.02, 0.0])
    assert np.allclose(performer_offset(stats, ref, CALM), [0.05, -0.02, 0.0], atol=1e-9)
    with pytest.raises(FactsError, match=r"reference take of shape \(10, 2\) does not fit statistics of 3"):
        performer_offset(stats, ref[:10, :2], CALM)
    with pytest.raises(FactsError, match="no label 'sad'"):
        performer_offset(stats, ref, {"mood": "sad"})


def test_moved_there_and_back_moment_matching_is_the_statistics_reference_map() -> None:
    stats, takes = two_styles()
    # a performer whose face sits 0.05 higher than the training one's, moving as it does
    own = takes["calm"] + 0.05
    expected = transfer_by_statistics(own, stats, CALM, LIVELY, "moments", reference=own, reference_style=CALM)
    y = on_performer(own, _moments(stats), stats, performer_offset(stats, own, CALM))
    calm, lively = stats.moments({0: 0}), stats.moments({0: 1})
    unclipped = (takes["calm"] - calm.mean) * lively.sd / calm.sd + lively.mean
    inside = (unclipped > stats.low) & (unclipped < stats.high)  # the shifted run clips to the training range
    assert inside.mean() > 0.9
    assert np.abs(y - expected)[inside].max() < 1e-5
    # without the reference the statistics read the raised face as livelier than it is
    plain = transfer_by_statistics(own, stats, CALM, LIVELY, "moments")
    assert np.abs(plain.mean(0) - expected.mean(0)).max() > 0.02


def test_a_generator_on_the_statistics_adds_to_the_reference_map_what_it_adds_to_moment_matching() -> None:
    stats, takes = two_styles()
    # moving 1.5 times as much: moved onto the training face, moment matching clips to the training range
    calm = stats.moments({0: 0}).mean
    own = calm + 0.05 + 1.5 * (takes["calm"] - calm)
    performer = Performer.of(stats, own, CALM)
    expected = transfer_by_statistics(own, stats, CALM, LIVELY, "moments", reference=own, reference_style=CALM)
    same = performer.run_on_statistics(own, _moments(stats), CALM, LIVELY)
    assert np.abs(same - expected).max() < 1e-5
    assert np.abs(performer.run(own, _moments(stats)) - expected).max() > 1e-3  # the training range cut it

    def adds(f: np.ndarray) -> np.ndarray:
        out = _moments(stats)(f)
        out[:, 2] += 0.01 * np.sin(np.arange(len(f)) / 7.0)
        return out
    y = performer.run_on_statistics(own, adds, CALM, LIVELY)
    assert np.abs(y[:, :2] - expected[:, :2]).max() < 1e-5
    assert np.allclose(y[:, 2] - expected[:, 2], 0.01 * np.sin(np.arange(len(own)) / 7.0), atol=1e-5)


def test_closure_keeping_on_the_speech_controls_names_the_rigs_speech_group() -> None:
    from facts.statistics.closure import ClosureKeeping
    from facts.toolkit.arkit import ARKIT_52

    names = tuple(ARKIT_52)
    speech = ClosureKeeping.on_speech("arkit", names)
    assert speech.take_quantile == 0.9 and {"jawOpen", "mouthFunnel", "mouthRollLower"} <= set(speech.controls)
    assert not {"mouthSmileLeft", "mouthFrownRight", "mouthPressLeft", "browInnerUp"} & set(speech.controls)
    # a rig whose controls name no speech control blends every lip-gap control
    assert ClosureKeeping.on_speech("custom", ("a", "b", "c")).controls == ("a", "b", "c")
    _, stats, _, x, shut = _closing_take()
    lips = _lips()
    y = transfer_by_statistics(x, stats, {"mood": "calm"}, {"mood": "lively"}, "moments",
                               closures=ClosureKeeping(0.9, ("a",)))
    free = transfer_by_statistics(x, stats, {"mood": "calm"}, {"mood": "lively"}, "moments", closures=False)
    assert (lips.gap(y)[shut] < CLOSED_GAP).mean() >= 0.9 and (lips.gap(free)[shut] >= CLOSED_GAP).mean() > 0.5
    assert np.array_equal(y[:, 1:], free[:, 1:])  # only the blended control moves
