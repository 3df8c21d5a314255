"""``net.viseme_causal``: a viseme path that reads no later frame, so G streams.

Checked: the causal features are, frame by frame, the smoothing window ending at the frame and
the earlier smoothed frames (a constant stays constant), read no later frame, and give over
chunks what one pass gives; a generator with a causal path is
unchanged at a frame by any change to later frames, streams chunk by chunk (1, 2, 7 frames)
to the same output and state as one pass, and refuses a state of the wrong size or a reader
with lookahead; the streaming ONNX export carries the larger state in its card and, chunk by
chunk, equals the offline export; the live relay over such an export equals offline
transfer; the trainer refuses a V with lookahead and ``viseme_causal`` without a path in one
line each, and trains and checkpoints a causal path (which ``facts info`` describes as one).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_generator_options import _code
from test_train_trainer import CPU, TINY, single_thread, store, viseme_ckpt  # noqa: F401 (fixtures)
from test_viseme_path import AXES, PATH_KEYS, N

from facts.devkit.tiny_models import data_info, style_generator_checkpoint
from facts.toolkit.errors import FactsError
from facts.toolkit.rigs import mouth_indices
from facts.train.checkpoint import build_model, describe, load_checkpoint
from facts.train.config import TrainConfig, load_config
from facts.train.networks import Generator, GeneratorOptions, NetSpec, VisemeReader
from facts.train.train_stargan import StarGANTrainer
from facts.train.train_viseme import VisemeTrainer
from facts.train.viseme_path import SMOOTHING, causal_features_from, history_frames


def test_default_is_off():
    assert TrainConfig().net.viseme_causal is False


def _causal_reference(p: torch.Tensor, context: int) -> torch.Tensor:
    """Frame by frame: the SMOOTHING window ending at each frame, then that value at the frame and
    the 2 context frames before it (indices before the take clamped to its first frame)."""
    w = torch.tensor(SMOOTHING) / sum(SMOOTHING)
    t = p.shape[1]
    s = torch.stack([sum(w[k] * p[:, max(i - len(w) + 1 + k, 0)] for k in range(len(w))) for i in range(t)], 1)
    return torch.stack([torch.cat([s[:, max(i - 2 * context + j, 0)] for j in range(2 * context + 1)], -1)
                        for i in range(t)], 1)


def test_causal_features_read_only_earlier_frames_and_chunk_like_one_pass():
    torch.manual_seed(0)
    const = torch.softmax(torch.randn(1, 1, 16), -1).expand(2, 11, 16)
    torch.testing.assert_close(causal_features_from(const, None, 2)[0], const.repeat(1, 1, 5))
    p = torch.randn(2, 11, 16)
    whole, _ = causal_features_from(p, None, 3)
    assert whole.shape == (2, 11, 16 * 7)
    torch.testing.assert_close(whole, _causal_reference(p, 3))
    # changing frame 6 on leaves the features of the frames before it alone
    q = p.clone()
    q[:, 6:] += 1.0
    torch.testing.assert_close(causal_features_from(q, None, 3)[0][:, :6], whole[:, :6])
    assert not torch.allclose(causal_features_from(q, None, 3)[0][:, 6:], whole[:, 6:])
    parts, history = [], None
    for lo, hi in ((0, 1), (1, 3), (3, 10), (10, 11)):
        feats, history = causal_features_from(p[:, lo:hi], history, 3)
        parts.append(feats)
        assert history.shape == (2, history_frames(3), 16)
    torch.testing.assert_close(torch.cat(parts, 1), whole)


def _causal_generator(context: int = 2, hidden: int = 0, lookahead: int = 0) -> Generator:
    reader = NetSpec(kind="viseme", n_controls=4, hidden=8, enc_blocks=1, dec_blocks=1, dropout=0.2,
                     viseme_lookahead=lookahead)
    path = VisemeReader(spec=reader, index=(0, 1, 2, 5), scale=(1.0, 2.0, 0.5, 1.0), shift=(0.0, 0.1, -0.2, 0.3),
                        columns=(0, 1, 2))
    spec = NetSpec(kind="generator", n_controls=N, axis_sizes=AXES, hidden=16, enc_blocks=1, dec_blocks=1,
                   generator=GeneratorOptions(style_to_output=True, style_scale=True, style_combos=True,
                                              viseme_path=path, viseme_context=context, viseme_causal=True,
                                              viseme_map_hidden=hidden))
    torch.manual_seed(3)
    g = Generator(spec).eval()
    with torch.no_grad():
        for param in [*g.viseme_map.parameters(), g.style_shift.weight, g.style_log_gain.weight, g.out.weight]:
            param.normal_(0.0, 0.3)
    return g


@pytest.mark.parametrize("hidden", [0, 8])
def test_causal_generator_ignores_later_frames_and_streams_like_one_pass(hidden):
    g = _causal_generator(hidden=hidden)
    assert g.state_size == 16 + 8 + history_frames(2) * 16 + 1
    x, code = torch.randn(2, 23, N), _code(2, (2, 1))
    with torch.no_grad():
        y, h = g(x, code)
        later = x.clone()
        later[:, 12:] += 2.0
        torch.testing.assert_close(g(later, code)[0][:, :12], y[:, :12])
        assert not torch.allclose(g(later, code)[0][:, 12:], y[:, 12:])
        for sizes in ((1,) * 23, (2,) * 11 + (1,), (7, 7, 7, 2)):
            state, outs, lo = torch.zeros(1, 2, g.state_size), [], 0
            for n in sizes:
                out, state = g(x[:, lo : lo + n], code, state)
                outs.append(out)
                lo += n
            torch.testing.assert_close(torch.cat(outs, 1), y, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(state, h, atol=1e-5, rtol=1e-5)
        with pytest.raises(ValueError, match=f"{g.state_size} numbers per take"):
            g(x, code, torch.zeros(1, 2, 16))


def test_a_causal_path_needs_a_causal_reader():
    with pytest.raises(ValueError, match="lookahead 0"):
        _causal_generator(lookahead=2)


@pytest.fixture(scope="module")
def causal_exports(tmp_path_factory):
    from facts.export.onnx_export import export_onnx

    d = tmp_path_factory.mktemp("causal")
    names = data_info().controls
    reader = NetSpec(kind="viseme", n_controls=len(names), hidden=8, enc_blocks=1, dec_blocks=1)
    path = VisemeReader(spec=reader, index=tuple(range(len(names))), scale=(1.0,) * len(names),
                        shift=(0.0,) * len(names), columns=tuple(mouth_indices("arkit", names)))
    ckpt = style_generator_checkpoint(d / "g.safetensors", style_scale=True, style_combos=True, viseme_path=path,
                                      viseme_context=2, viseme_causal=True, viseme_map_hidden=8)
    return ckpt, export_onnx(ckpt, d / "g.onnx"), export_onnx(ckpt, d / "s.onnx", streaming=True)


def test_streaming_export_of_a_causal_path_equals_the_offline_export(causal_exports):
    from facts.export.backends import open_generator, open_streaming

    ckpt, offline, stream = causal_exports
    size = build_model(load_checkpoint(ckpt), "generator").state_size
    assert stream.card["hidden"] == size > 16 and stream.card["parity"]["max_abs_error"] <= 1e-4
    # the streaming parity check ran a second chunk from the carried state (the history's branch)
    assert {c["chunks"] for c in stream.card["parity"]["cases"]} == {2}
    assert {c["chunks"] for c in offline.card["parity"]["cases"]} == {1}
    gen, sgen = open_generator(offline.path), open_streaming(stream.path, threads=1)
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (2, 40, len(gen.controls))).astype(np.float32)
    code = np.zeros((2, 5), np.float32)
    code[:, [0, 4]] = 1.0
    whole = gen.run(x, code)
    state, outs = sgen.zero_state(2), []
    for lo in range(0, 40, 3):
        out, state = sgen.step(x[:, lo : lo + 3], code, state)
        outs.append(out)
    np.testing.assert_allclose(np.concatenate(outs, 1), whole, atol=1e-5)
    assert float(np.abs(whole - x).max()) > 1e-2


def test_live_relay_over_a_causal_path_equals_offline(causal_exports):
    from facts.export.backends import open_generator, open_streaming
    from facts.export.live import Relay, clip_packets, packet_columns
    from facts.export.transfer import style_code
    from facts.toolkit.clip import Clip
    from facts.toolkit.livelink_udp import VALUE_NAMES, decode, encode

    _, offline, stream = causal_exports
    gen = open_generator(offline.path)
    rng = np.random.default_rng(1)
    clip = Clip(rng.uniform(0, 1, (30, 61)).astype(np.float32), VALUE_NAMES, 60.0)
    sgen = open_streaming(stream.path, threads=1)
    relay = Relay(sgen, {"emotion": "sad", "actor": "B"})
    got = np.stack([decode(relay.process(encode(p), 0.0)).values for p in clip_packets(clip, "S")])
    cols = packet_columns(sgen)
    want = gen.run(clip.values[None][:, :, cols], style_code(gen, {"emotion": "sad", "actor": "B"})[None])[0]
    np.testing.assert_allclose(got[:, cols], want, atol=1e-5)


def test_trainer_refuses_a_lookahead_v_and_a_causal_flag_without_a_path(store, viseme_ckpt, tmp_path):  # noqa: F811
    v = viseme_ckpt / "best.safetensors"
    ahead = tmp_path / "v-ahead"
    with single_thread():
        VisemeTrainer(load_config(None, TINY + ["steps=2", "net.viseme_lookahead=2", "val.every=2", "ckpt.every=2"]),
                      store, ahead, CPU).fit()
    base = TINY + ["steps=2", "loss.mouth=none", *PATH_KEYS, "net.viseme_causal=true"]
    for keys, message in ((base + [f"viseme_checkpoint={ahead / 'final.safetensors'}"], "net.viseme_lookahead=0"),
                          (base + [f"viseme_checkpoint={v}", "net.viseme_path="], "needs net.viseme_path")):
        with pytest.raises(FactsError, match=message) as e:
            StarGANTrainer(load_config(None, keys), store, tmp_path / "g", CPU)
        assert "\n" not in str(e.value)


def test_trainer_fits_and_checkpoints_a_causal_path(store, viseme_ckpt, tmp_path):  # noqa: F811
    keys = TINY + ["steps=4", "loss.mouth=viseme", "val.every=4", "ckpt.every=4", "gan.freeze_style_path=true",
                   f"viseme_checkpoint={viseme_ckpt / 'best.safetensors'}", *PATH_KEYS, "net.viseme_causal=true"]
    with single_thread():
        trainer = StarGANTrainer(load_config(None, keys), store, tmp_path / "g", CPU)
        g = trainer.nets["generator"]
        assert g.viseme_causal and float(g.viseme_map.weight.abs().max()) > 0  # the ridge fit of causal features
        trainer.fit()
    rebuilt = build_model(load_checkpoint(tmp_path / "g" / "final.safetensors"), "generator")
    assert rebuilt.viseme_causal and rebuilt.state_size == g.state_size
    assert any("the 4 frames before each frame and itself" in line and "(causal: streams)" in line
               for line in describe(tmp_path / "g" / "final.safetensors"))
    x, code = torch.randn(1, 20, len(store.control_names)), torch.tensor([[0.0, 1.0, 0.0]])
    with torch.no_grad():
        torch.testing.assert_close(rebuilt(x, code)[0], g.eval()(x, code)[0])
