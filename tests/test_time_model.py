"""One time model offline and live: drifting clocks, dropped frames, 30 Hz phones, gaps, records."""

from __future__ import annotations

import numpy as np
import pytest
from retimed import retimed_take

from facts.cli import main
from facts.devkit.tiny_models import make_checkpoint
from facts.export.backends import open_generator, open_streaming
from facts.export.live import Recorder, Relay, clip_packets
from facts.export.onnx_export import export_onnx
from facts.export.transfer import style_code, transfer_clip
from facts.toolkit.formats import read_clip
from facts.toolkit.frame_grid import (
    STALE,
    START,
    STEP,
    FrameClock,
    _segment_inputs,
    between,
    clip_ticks,
    plan_rows,
    to_ticks,
)
from facts.toolkit.livelink_udp import decode, encode

STYLE = {"emotion": "happy", "actor": "A"}


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("time-models")
    ckpt = make_checkpoint(d / "g.safetensors", hidden=32)
    return {"offline": export_onnx(ckpt, d / "g.onnx").path,
            "stream": export_onnx(ckpt, d / "stream.onnx", streaming=True).path}


@pytest.fixture(scope="module")
def takes(samples, tmp_path_factory):
    """Real rows with real and rewritten timecodes: dropped frames (the sample as it is), a 60 Hz
    phone at 59.90 fps with jitter, a 30 Hz phone at 29.95 fps, and a 1.3 s gap."""
    d = tmp_path_factory.mktemp("retimed")
    s07 = samples / "livelinkface" / "S07-001.csv"
    return {
        "dropped frames": s07,
        "59.90 fps": retimed_take(s07, d / "drift60.csv", 59.90, jitter=2, rows=1300),
        "29.95 fps": retimed_take(s07, d / "drift30.csv", 29.95, rows=700),
        "gap": retimed_take(s07, d / "gap.csv", 30.0, rows=300, drop=tuple(range(100, 140))),
    }


def _live(gen, clip, recorder=None):
    relay = Relay(gen, STYLE, recorder=recorder)
    out = [relay.process(encode(p), 0.0) for p in clip_packets(clip, "T")]
    return np.array([decode(o).values for o in out]), relay


@pytest.mark.parametrize("kind", ["dropped frames", "59.90 fps", "29.95 fps", "gap"])
def test_live_equals_offline_and_a_recording_redone_equals_its_output(models, takes, kind, tmp_path):
    clip = read_clip(takes[kind])
    gen = open_generator(models["offline"])
    offline = transfer_clip(clip, gen, style_code(gen, STYLE))
    expected = np.array([p.values for p in clip_packets(offline, "T")])
    recorder = Recorder(tmp_path / "rec")
    live, relay = _live(open_streaming(models["stream"], threads=1), clip, recorder)
    np.testing.assert_allclose(live, expected, atol=1e-5)
    assert np.abs(live - np.array([p.values for p in clip_packets(clip, "T")])).max() > 1e-2  # the face moved
    paths = recorder.write()
    assert relay.stats.resets == (1 if kind == "gap" else 0) and len(paths) == 2 * (relay.stats.resets + 1)
    for rec_in in paths[::2]:
        redo = tmp_path / f"redo-{rec_in.name}"
        assert main(["transfer", str(rec_in), "--model", str(models["offline"]), "--style", "emotion=happy,actor=A",
                     "-o", str(redo)]) == 0
        rec_out = read_clip(rec_in.with_name(rec_in.name.replace("-in.csv", "-out.csv")))
        np.testing.assert_allclose(read_clip(redo).values, rec_out.values, atol=1e-5)


def test_a_thirty_hz_phone_numbered_in_twos_on_a_sixty_base_gets_in_between_frames(models, samples):
    clip = read_clip(samples / "livelinkface" / "S07-001.csv")
    gen = open_streaming(models["stream"], threads=1)
    at_30 = clip_packets(clip, "T")[:300]
    assert {p.rate_numerator for p in at_30} == {30}
    on_60 = [p.replace(frame=2 * p.frame, rate_numerator=60) for p in at_30]
    a, b = Relay(gen, STYLE), Relay(gen, STYLE)
    out_30 = [decode(a.process(encode(p), 0.0)).values for p in at_30]
    out_60 = [decode(b.process(encode(p), 0.0)).values for p in on_60]
    np.testing.assert_array_equal(out_30, out_60)
    frame_for_frame = Relay(gen, STYLE)
    flat = [decode(frame_for_frame.process(encode(p.replace(frame=i, rate_numerator=60)), 0.0)).values
            for i, p in enumerate(at_30)]
    assert np.abs(np.array(flat) - np.array(out_60)).max() > 1e-3  # the in-between frames matter


def test_the_clock_places_drifting_dropped_stale_and_gapped_rows():
    clock = FrameClock(60.0, reset_after=0.5)
    ticks = [to_ticks(i / 59.9) for i in range(1300)]
    kinds = [clock.place(t) for t in ticks]
    assert kinds[0] == (START, 1)
    steps = [k for kind, k in kinds[1:]]
    assert set(steps) == {1, 2} and steps.count(2) == 2  # 1300 rows at 59.90 fps: 1302 frames
    assert clock.place(ticks[-1]) == (STALE, 0) and clock.place(ticks[-2]) == (STALE, 0)
    assert clock.place(ticks[-1] + 3000) == (STEP, 3)  # 3 frames later: a dropped pair bridged
    assert clock.place(ticks[-1] + 3000 + 31000) == (START, 1) and clock.segments == 2  # a 0.52 s gap
    fast = FrameClock(60.0)
    assert [fast.place(to_ticks(i / 240))[1] for i in range(5)] == [1, 1, 1, 1, 1] and fast.lag > 0
    plan = plan_rows([0, 1000, 1000, 4000, 60000 * 2], 60.0)
    assert plan.frame.tolist() == [0, 1, 1, 4, 0] and plan.stale.tolist() == [False, False, True, False, False]
    assert plan.segment.tolist() == [0, 0, 0, 0, 1] and plan.n_frames == 6


def test_offline_in_between_frames_are_bit_for_bit_the_relays():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (6, 52))
    frames = np.array([0, 1, 3, 4, 8, 9])
    grid = _segment_inputs(x, frames)
    fed = [between(None, x[0], 1)] + [between(x[i - 1], x[i], int(frames[i] - frames[i - 1])) for i in range(1, 6)]
    np.testing.assert_array_equal(grid, np.concatenate(fed))


def test_transfer_of_a_take_with_a_repeated_timecode_keeps_the_output_before(models, takes, tmp_path):
    src = takes["29.95 fps"]
    lines = src.read_text().split("\n")
    lines[51] = lines[50].split(",", 1)[0] + "," + lines[51].split(",", 1)[1]  # row 50 repeats row 49's time
    path = tmp_path / "repeat.csv"
    path.write_text("\n".join(lines))
    clip = read_clip(path)
    gen = open_generator(models["offline"])
    out = transfer_clip(clip, gen, style_code(gen, STYLE)).values
    cols = [clip.names.index(n) for n in clip.names if not n.startswith(("Head", "LeftEye", "RightEye"))]
    np.testing.assert_array_equal(out[50, cols], out[49, cols])
    relay = Relay(open_streaming(models["stream"], threads=1), STYLE)
    live = [relay.process(encode(p), 0.0) for p in clip_packets(clip, "T")]
    assert live[50] is None and relay.stats.stale == 1  # the relay drops it as stale
    expected = np.array([p.values for p in clip_packets(clip.replace(values=out), "T")])
    np.testing.assert_allclose([decode(v).values for v in live if v is not None], np.delete(expected, 50, 0),
                               atol=1e-5)
    assert clip_ticks(clip)[50] == clip_ticks(clip)[49]


def test_info_says_what_the_time_model_does_with_a_take(takes, tmp_path, capsys):
    assert main(["info", "--brief", str(takes["59.90 fps"])]) == 0
    out = capsys.readouterr().out
    assert "measured 59.90 fps" in out
    assert ("time model: on a 60 fps model, facts transfer and facts live alike run 1302 network frames for 1300 rows, "
            "one output per row, nothing resampled: 2 in-between frames beyond 1 a row") in out
    assert main(["info", "--brief", str(takes["gap"])]) == 0
    assert "2 segments (gaps over 0.5 s start afresh)" in capsys.readouterr().out
    fast = retimed_take(takes["dropped frames"], tmp_path / "fast.csv", 120.0, rows=200)
    assert main(["info", "--brief", "--model-fps", "60", str(fast)]) == 0
    assert "rows at 120 fps are faster than a 60 fps model: facts transfer resamples" in capsys.readouterr().out
    headset = tmp_path / "headset.csv"  # 25 fps rows land 2 or 3 frames apart by their rate alone
    headset.write_text("time,jawOpen\n" + "".join(f"{i / 25:.2f},0.1\n" for i in range(100)))
    assert main(["info", "--brief", str(headset)]) == 0
    out = capsys.readouterr().out
    assert "rows at 25 fps go 2 or 3 frames apart (2.4 a row on average)" in out and "slow clock" not in out
