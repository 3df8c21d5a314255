"""facts live: the relay over loopback equals offline facts transfer; robustness, controls, recording, CLI."""

from __future__ import annotations

import json
import queue
import socket
import threading
from collections import Counter

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from facts.cli import main
from facts.devkit.tiny_models import data_info, make_checkpoint
from facts.export.backends import open_streaming
from facts.export.live import (
    MAX_SUBJECTS,
    Recorder,
    Relay,
    RelayStats,
    clip_packets,
    open_socket,
    parse_address,
    resolve_address,
    send_take,
    serve,
)
from facts.export.onnx_export import export_onnx
from facts.toolkit.arkit import LIVE_LINK_FACE_ROTATIONS
from facts.toolkit.clip import Clip
from facts.toolkit.curve_resample import resample_clip
from facts.toolkit.errors import FactsError
from facts.toolkit.formats import read_clip, write_clip
from facts.toolkit.livelink_udp import VALUE_NAMES, decode, encode
from facts.train.checkpoint import save_checkpoint
from facts.train.networks import NetSpec, build_network

STYLE = {"emotion": "happy", "actor": "A"}
ROT = [VALUE_NAMES.index(n) for n in LIVE_LINK_FACE_ROTATIONS]
LOOPBACK = ("127.0.0.1", 0)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("live-models")
    ckpt = make_checkpoint(d / "g.safetensors")
    return {"offline": export_onnx(ckpt, d / "g.onnx").path,
            "stream": export_onnx(ckpt, d / "stream.onnx", streaming=True).path}


@pytest.fixture(scope="module")
def gen(models):
    return open_streaming(models["stream"], threads=1)


@pytest.fixture(scope="module")
def take(samples, tmp_path_factory):
    """The first 4 s (120 rows at 30 Hz) of the real Live Link Face sample, as a file."""
    clip = read_clip(samples / "livelinkface" / "S07-001.csv")
    short = clip.replace(values=clip.values[:120],
                         extras={**clip.extras, "llf_timecodes": clip.extras["llf_timecodes"][:120]})
    return write_clip(short, tmp_path_factory.mktemp("take") / "S07.csv")


def _relay_over_loopback(gen, packets, **relay_kw):
    """Play packets through a relay thread over 127.0.0.1, one at a time; the decoded replies."""
    relay = Relay(gen, STYLE, **relay_kw)
    listen, receive = open_socket(LOOPBACK), open_socket(LOOPBACK, timeout=5.0)
    stop = threading.Event()
    worker = threading.Thread(target=serve, args=(relay, listen, receive.getsockname()),
                              kwargs={"stop": stop, "duration": 60.0})
    worker.start()
    out = []
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
            for p in packets:
                sender.sendto(encode(p), listen.getsockname())
                out.append(decode(receive.recv(65536)))
    finally:
        stop.set()
        worker.join(10)
        listen.close()
        receive.close()
    assert not worker.is_alive()
    return out, relay


@pytest.mark.parametrize("fps", [30.0, 60.0])
def test_loopback_relay_equals_offline_transfer(models, gen, take, tmp_path, fps):
    src = take
    if fps == 60.0:  # the model's own rate: frame for frame; 30 Hz exercises the in-between frames
        src = write_clip(resample_clip(read_clip(take), 60.0), tmp_path / "S07-60.npz")
    clip = read_clip(src)
    offline = tmp_path / f"offline{src.suffix}"
    assert main(["transfer", str(src), "--model", str(models["offline"]), "--style", "emotion=happy,actor=A",
                 "-o", str(offline)]) == 0
    expected = clip_packets(read_clip(offline), "S07")
    sent = clip_packets(clip, "S07")
    got, relay = _relay_over_loopback(gen, sent)
    assert len(got) == len(expected) == clip.n_frames and relay.stats.sent == clip.n_frames
    for i, (g, e, s) in enumerate(zip(got, expected, sent)):
        np.testing.assert_allclose(g.values, e.values, atol=1e-5, err_msg=f"frame {i}")
        assert (g.subject, g.frame, g.subframe, g.device_id) == (s.subject, s.frame, s.subframe, s.device_id)
        np.testing.assert_array_equal(g.values[ROT], s.values[ROT])
    moved = max(float(np.abs(g.values - s.values).max()) for g, s in zip(got, sent))
    assert moved > 1e-2  # the model did change the face


def _packets(n: int, subject: str = "A", seed: int = 0, start: int = 0):
    rng = np.random.default_rng(seed)
    clip = Clip(rng.uniform(0, 1, (n, 61)).astype(np.float32), VALUE_NAMES, 60.0)
    return [p.replace(frame=p.frame + start) for p in clip_packets(clip, subject)]


def _run(relay, packets, now=0.0):
    return [relay.process(encode(p), now) for p in packets]


def test_duplicates_and_late_frames_are_dropped_by_frame_time(gen):
    ps = _packets(5)
    clean = _run(Relay(gen, STYLE), ps)
    relay = Relay(gen, STYLE)
    got = _run(relay, [ps[0], ps[1], ps[2], ps[2], ps[1], ps[3], ps[4], ps[0]])
    assert [g is None for g in got] == [False, False, False, True, True, False, False, True]
    assert [g for g in got if g is not None] == clean
    assert (relay.stats.stale, relay.stats.resets) == (3, 0)


def test_a_gap_resets_the_state_and_subjects_have_their_own(gen):
    a, late = _packets(6), _packets(3, seed=1, start=1000)
    relay = Relay(gen, STYLE, reset_after=0.5)
    _run(relay, a)
    after_gap = _run(relay, late)
    assert after_gap == _run(Relay(gen, STYLE), late) and relay.stats.resets == 1
    b = _packets(6, "B", seed=2)
    alone_a, alone_b = _run(Relay(gen, STYLE), a), _run(Relay(gen, STYLE), b)
    both = Relay(gen, STYLE)
    mixed = [both.process(encode(p), 0.0) for pair in zip(a, b) for p in pair]
    assert mixed[0::2] == alone_a and mixed[1::2] == alone_b
    assert alone_a[1] != _run(Relay(gen, STYLE), a[1:2])[0]  # the state carried changes the output
    crowd = Relay(gen, STYLE)
    for k in range(MAX_SUBJECTS + 10):
        crowd.process(encode(a[0].replace(subject=f"s{k}")), 0.0)
    assert len(crowd._subjects) == MAX_SUBJECTS


def test_subject_override_and_pass_through(gen):
    p = _packets(1)[0]
    out = decode(Relay(gen, STYLE, subject="Hero").process(encode(p), 0.0))
    assert out.subject == "Hero" and out.device_id == p.device_id
    np.testing.assert_array_equal(out.values[ROT], p.values[ROT])


_valid = [encode(p) for p in _packets(40, seed=3)]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.one_of(st.binary(max_size=400),
                          st.tuples(st.integers(0, 39), st.integers(0, 400), st.integers(0, 255)).map(
                              lambda t: _valid[t[0]][:t[1] % 300] + bytes([t[2]]) + _valid[t[0]][t[1] % 300 + 1:]),
                          st.sampled_from(_valid)), max_size=30))
def test_fuzzed_packets_never_stop_the_relay(gen, datagrams):
    relay = Relay(gen, STYLE)
    for d in datagrams:
        out = relay.process(d, 0.0)
        assert out is None or np.isfinite(decode(out).values).all()
    fresh = _packets(1, "after-fuzz", seed=9)[0]
    assert relay.process(encode(fresh), 0.0) is not None
    assert relay.stats.received == len(datagrams) + 1


def test_garbage_over_loopback_then_the_take_still_relays(gen):
    relay = Relay(gen, STYLE)
    listen, receive = open_socket(LOOPBACK), open_socket(LOOPBACK, timeout=5.0)
    stop = threading.Event()
    worker = threading.Thread(target=serve, args=(relay, listen, receive.getsockname()),
                              kwargs={"stop": stop, "duration": 30.0})
    worker.start()
    rng = np.random.default_rng(0)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for n in range(50):
                s.sendto(rng.bytes(int(rng.integers(1, 300))), listen.getsockname())
            s.sendto(b"\x06", listen.getsockname())
            p = _packets(1)[0]
            s.sendto(encode(p), listen.getsockname())
            assert decode(receive.recv(65536)).frame == p.frame
    finally:
        stop.set()
        worker.join(10)
        listen.close()
        receive.close()
    assert relay.stats.malformed == 51 and relay.stats.sent == 1


def test_style_commands_cross_fade(gen):
    relay = Relay(gen, STYLE, fade=1.0)
    happy = relay.fader.code(0.0).copy()
    assert "fading to style emotion=sad,actor=A" in relay.command("style emotion=sad", now=10.0)
    sad = relay.fader.code(11.0).copy()
    np.testing.assert_allclose(relay.fader.code(10.5), (happy + sad) / 2, atol=1e-7)
    np.testing.assert_allclose(sad, [[0, 0, 1, 1, 0]])
    with pytest.raises(FactsError, match="--from"):
        relay.command("strength 0.5", now=20.0)
    assert relay.strength == 1.0  # a refused command changes nothing
    relay.command("from emotion=neutral,actor=A", now=20.0)
    relay.command("strength 0.5", now=20.0)
    np.testing.assert_allclose(relay.fader.code(30.0), [[0, 0.5, 0.5, 1, 0]])
    for bad in ("style emotion=glum", "strength much", "dance"):
        with pytest.raises(FactsError):
            relay.command(bad)
    assert "in 0" in relay.command("status")
    # The first frames after a change already move towards the new style.
    p = _packets(1)[0]
    mid = Relay(gen, STYLE, fade=1.0)
    mid.command("style emotion=sad", now=0.0)
    assert mid.process(encode(p), 0.5) not in (Relay(gen, STYLE).process(encode(p), 0.0),
                                               Relay(gen, {"emotion": "sad", "actor": "A"}).process(encode(p), 0.0))


def test_commands_through_serve_and_quit(gen):
    relay = Relay(gen, STYLE, fade=0.0)
    listen = open_socket(LOOPBACK)
    commands: queue.Queue[str] = queue.Queue()
    for line in ("style emotion=sad", "bogus", "quit"):
        commands.put(line)
    replies: list[str] = []
    serve(relay, listen, ("127.0.0.1", 9), commands=commands, on_reply=replies.append, duration=10.0)
    listen.close()
    assert relay.target["emotion"] == "sad" and replies[1].startswith("error: unknown command")


def test_recording_redone_offline_matches(gen, models, take, tmp_path):
    recorder = Recorder(tmp_path / "rec")
    relay = Relay(gen, STYLE, recorder=recorder)
    ps = clip_packets(read_clip(take), "S07")
    _run(relay, ps[:50] + ps[45:50] + ps[50:])
    paths = recorder.write()
    assert [p.name for p in paths] == ["S07-000-in.csv", "S07-000-out.csv"]
    rec_in, rec_out = read_clip(paths[0]), read_clip(paths[1])
    assert rec_in.n_frames == len(ps) and rec_in.fps == 30.0
    np.testing.assert_allclose(rec_in.values, read_clip(take).values, atol=1e-9)
    redo = tmp_path / "redo.csv"
    assert main(["transfer", str(paths[0]), "--model", str(models["offline"]), "--style", "emotion=happy,actor=A",
                 "-o", str(redo)]) == 0
    np.testing.assert_allclose(read_clip(redo).values, rec_out.values, atol=1e-5)


def _foreign_checkpoint(path):
    controls = tuple(f"CTRL_expressions_thing{i}" for i in range(8))
    info = data_info(controls)
    spec = NetSpec(kind="generator", n_controls=8, axis_sizes=(3, 2), hidden=8, enc_blocks=1, dec_blocks=1)
    torch.manual_seed(0)
    return save_checkpoint(path, "stargan", {"generator": build_network(spec)}, info, {"test": True}, step=1)


def test_refuses_offline_and_non_arkit_models(models, tmp_path, capsys):
    with pytest.raises(FactsError, match="--streaming"):
        open_streaming(models["offline"])
    foreign = export_onnx(_foreign_checkpoint(tmp_path / "mh.safetensors"), tmp_path / "mh.onnx", streaming=True)
    with pytest.raises(FactsError, match="not ARKit blendshapes .*CTRL_expressions_thing0"):
        Relay(open_streaming(foreign.path), {"emotion": "happy"})
    assert main(["live", "--model", str(models["offline"]), "--style", "emotion=happy,actor=A",
                 "--send", "127.0.0.1:9"]) == 1
    err = capsys.readouterr().err
    assert "--streaming" in err and len(err.strip().splitlines()) == 1


def test_cli_replay_and_relay(models, take, tmp_path, capsys):
    receive = open_socket(LOOPBACK, timeout=0.2)
    listen = open_socket(LOOPBACK)
    port = listen.getsockname()[1]
    listen.close()  # the CLI binds it again
    rec = tmp_path / "rec"
    argv = ["live", "--model", str(models["stream"]), "--style", "emotion=happy,actor=A", "--listen",
            f"127.0.0.1:{port}", "--send", f"127.0.0.1:{receive.getsockname()[1]}", "--duration", "4",
            "--record", str(rec), "--subject", "Hero"]
    result: list[int] = []
    worker = threading.Thread(target=lambda: result.append(main(argv)))
    worker.start()
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            for p in _packets(50, "probe"):  # until the relay is listening
                probe.sendto(encode(p), ("127.0.0.1", port))
                try:
                    receive.recv(65536)
                    break
                except TimeoutError:
                    continue
        assert main(["live", "--replay", str(take), "--send", f"127.0.0.1:{port}", "--speed", "0"]) == 0
        receive.settimeout(5.0)
        got = [decode(receive.recv(65536)) for _ in range(120)]
    finally:
        receive.close()
    worker.join(60)
    assert result == [0]
    assert all(p.subject == "Hero" for p in got) and [p.frame for p in got] == sorted(p.frame for p in got)
    out = capsys.readouterr().out
    assert "sent 120 packets" in out and "wrote 4 takes" in out
    assert {p.name for p in rec.iterdir()} >= {"S07-000-in.csv", "S07-000-out.csv"}
    assert read_clip(rec / "S07-000-in.csv").n_frames == 120


def test_processing_times_keep_the_most_recent():
    stats = RelayStats(times=np.zeros(4))
    for k in range(3):
        stats.add_time(k)
    np.testing.assert_array_equal(stats.recent_times(), [0, 1, 2])
    for k in range(3, 10):
        stats.add_time(k)
    np.testing.assert_array_equal(stats.recent_times(), [6, 7, 8, 9])
    np.testing.assert_array_equal(stats.recent_times(last=2), [8, 9])
    assert "p50 8500.00 ms p99 8990.00 ms" in stats.line(last=2)


def test_a_stream_faster_than_the_model_warns_once_and_goes_frame_for_frame(gen):
    warnings: list[str] = []
    relay = Relay(gen, STYLE, warn=warnings.append)
    fast = [p.replace(rate_numerator=240) for p in _packets(40)]
    outs = _run(relay, fast)
    assert all(out is not None for out in outs) and relay.stats.resets == 0
    assert len(warnings) == 1 and "faster than the model's 60 fps" in warnings[0]
    same = [decode(out).values for out in _run(Relay(gen, STYLE), _packets(40))]  # one frame per packet
    np.testing.assert_array_equal([decode(out).values for out in outs], same)
    slow = [p.replace(rate_numerator=1, rate_denominator=2**31 - 1) for p in _packets(3)]
    relay = Relay(gen, STYLE)
    assert all(out is not None for out in _run(relay, slow)) and relay.stats.resets == 2  # each a fresh start
    with pytest.raises(FactsError, match="--subject"):
        Relay(gen, STYLE, subject="")
    for bad in (float("nan"), float("inf"), 0.0, 11.0):
        with pytest.raises(FactsError, match="reset-after"):
            Relay(gen, STYLE, reset_after=bad)


def test_recorded_subjects_get_bounded_unique_file_names_and_an_index(gen, tmp_path):
    recorder = Recorder(tmp_path / "rec")
    relay = Relay(gen, STYLE, recorder=recorder)
    long_name = "x" * 300  # the protocol allows up to 1024 bytes
    same_clean = [chr(0x4E00 + k) for k in range(220)] + list("/\\:*?<>|")  # every one cleans to "_"
    crowd = same_clean + ["a/b", "a_b", long_name]
    for name in crowd:
        _run(relay, _packets(2, name))
    paths = recorder.write()
    assert len(paths) == 2 * len(crowd) and len({p.name for p in paths}) == len(paths)
    assert max(len(p.name) for p in paths) <= 40 + 9 + 12 and "a_b-000-in.csv" in {p.name for p in paths}
    index = json.loads((tmp_path / "rec" / "recording.json").read_text(encoding="utf-8"))
    assert (index["schema"], index["version"]) == ("facts.live-recording", 1)
    by_subject = {t["subject"]: t for t in index["takes"]}
    assert set(by_subject) == set(crowd) and by_subject[long_name]["frames"] == 2
    back = read_clip(tmp_path / "rec" / by_subject[long_name]["in"])
    assert back.n_frames == 2


def test_recording_is_bounded_and_says_what_it_left_out(gen, tmp_path):
    said: list[str] = []
    recorder = Recorder(tmp_path / "rec", max_takes=3, max_frames=10, warn=said.append)
    relay = Relay(gen, STYLE, recorder=recorder)
    for k in range(8):
        assert all(out is not None for out in _run(relay, _packets(3, f"flood{k}")))  # still relayed
    assert recorder.frames == 9 and recorder.frames_left_out == 15 and recorder.takes_left_out == 5
    _run(relay, _packets(4, "flood0", start=3))
    assert recorder.frames == 10 and recorder.frames_left_out == 18
    assert len(recorder.write()) == 6 and len(said) == 2
    assert recorder.left_out_line() == ("not recorded: 18 frames (5 takes beyond the 3-take limit; "
                                        "at most 10 frames in all)")


def test_send_take_paces_by_frame_times_and_stops():
    receive = open_socket(LOOPBACK, timeout=2.0)
    stop = threading.Event()
    stop.set()
    assert send_take(_packets(5), receive.getsockname(), stop=stop) == 0
    assert send_take(_packets(3), receive.getsockname(), speed=10.0) == 3
    assert decode(receive.recv(65536)).frame == 0
    receive.close()
    errors: Counter = Counter()
    nobody = open_socket(LOOPBACK)
    port = nobody.getsockname()[1]
    nobody.close()
    send_take(_packets(6), ("127.0.0.1", port), speed=0, errors=errors)
    assert set(errors) <= {"nobody listening there (port unreachable)"}


def test_refusals_are_counted_by_kind_with_their_first_reason(gen):
    relay = Relay(gen, STYLE)
    good = _packets(3)
    wild = good[1].values.copy()
    wild[VALUE_NAMES.index("HeadYaw")] = 1e30
    odd_shape = good[1].values.copy()
    odd_shape[VALUE_NAMES.index("JawOpen")] = 7.0
    nan = good[1].values.copy()
    nan[0] = np.nan
    datagrams = [encode(good[0]), b"\x06\x00", encode(good[1])[:-245] + b"\x34" + encode(good[1])[-244:],
                 encode(good[1].replace(values=nan)), encode(good[1].replace(subframe=0.0, rate_numerator=60)),
                 encode(good[1].replace(values=wild)), encode(good[1].replace(values=odd_shape)),
                 encode(good[0]), encode(good[1]), encode(good[2])]
    datagrams[4] = datagrams[4][:-253] + (0).to_bytes(4, "big") + datagrams[4][-249:]  # rate 0/1
    outs = [relay.process(d, 0.0) for d in datagrams]
    assert [o is not None for o in outs] == [True] + [False] * 7 + [True, True]
    line = relay.stats.line()
    assert "refused 7 (malformed 1, wrong count 1, bad frame time 1, non-finite 1, out of range 2, stale 1)" in line
    reasons = relay.stats.reasons()
    assert len(reasons) == 6 and "HeadYaw is 1e+30 rad, beyond half a turn" in reasons[4]
    assert "JawOpen" not in reasons[4] and reasons[5].startswith("refused 1 stale packet (first: subject 'A'")


def test_addresses_parse_strictly_and_resolve():
    assert parse_address("11111", "--listen") == ("127.0.0.1", 11111)
    assert parse_address("0.0.0.0:11111", "--listen") == ("0.0.0.0", 11111)
    assert parse_address("localhost:0", "--listen") == ("localhost", 0)
    for bad in ("host:", "host:port", ":11", "127.0.0.1:70000", "1.2.3.4: 11", "1.2.3.4:+11", "1.2.3.4:1_1"):
        with pytest.raises(FactsError, match="HOST:PORT"):
            parse_address(bad, "--send")
    for bad in ("0:11111", "127.1:11111", "1.2.3.4.5:1"):
        with pytest.raises(FactsError, match="not an IPv4 address"):
            parse_address(bad, "--listen")
    assert resolve_address("localhost:11112", "--send", sending=True).pair == ("127.0.0.1", 11112)
    with pytest.raises(FactsError, match="port 0 cannot be sent to"):
        resolve_address("127.0.0.1:0", "--send", sending=True)
    with pytest.raises(FactsError, match="cannot resolve the host 'unreal.invalid'"):
        resolve_address("unreal.invalid:11112", "--send", sending=True)


@pytest.mark.parametrize("argv, message", [
    (["--send", "unreal.invalid:11112"], "cannot resolve the host 'unreal.invalid'"),
    (["--send", "127.0.0.1:11112", "--listen", "0:11111"], "'0' is not an IPv4 address"),
    (["--send", "127.0.0.1:11112", "--reset-after", "nan"], "--reset-after must be more than 0"),
    (["--send", "127.0.0.1:11112", "--fade", "inf"], "--fade must be a number"),
])
def test_cli_refuses_bad_addresses_and_numbers_in_one_line(models, argv, message, capsys):
    assert main(["live", "--model", str(models["stream"]), "--style", "emotion=happy,actor=A", *argv]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_cli_shows_the_port_it_bound_and_why_it_refused(models, capsys):
    assert main(["live", "--model", str(models["stream"]), "--style", "emotion=happy,actor=A", "--listen",
                 "127.0.0.1:0", "--send", "127.0.0.1:9", "--duration", "0.3"]) == 0
    err = capsys.readouterr().err
    banner = next(line for line in err.splitlines() if line.startswith("relaying "))
    port = int(banner.split()[1].rsplit(":", 1)[1])
    assert port > 0 and "-> 127.0.0.1:9" in banner


def test_replay_says_what_it_sends_for_lost_rows(tmp_path, samples, capsys):
    src = (samples / "livelinkface" / "S07-001.csv").read_text().split("\n")
    for i in range(11, 21):  # rows 10..19: the phone lost the face
        src[i] = src[i].split(",", 1)[0] + ",0"
    take = tmp_path / "lost.csv"
    take.write_text("\n".join(src[:61]) + "\n")
    receive = open_socket(LOOPBACK, timeout=2.0)
    port = receive.getsockname()[1]
    assert main(["live", "--replay", str(take), "--send", f"127.0.0.1:{port}", "--speed", "0"]) == 0
    captured = capsys.readouterr()
    assert "10 lost frames in 1 span" in captured.err and "sent as frames filled by --lost interpolate" in captured.err
    assert "sent 60 packets" in captured.out
    assert main(["live", "--replay", str(take), "--send", f"127.0.0.1:{port}", "--speed", "0", "--lost", "skip"]) == 0
    captured = capsys.readouterr()
    assert "not sent (--lost skip)" in captured.err and "sent 50 packets" in captured.out
    receive.close()
