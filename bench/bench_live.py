"""Live relay latency on loopback: the paper-size streaming generator beside an identity model.

Builds a random-weight generator of the paper's size (hidden 256, 2+2 residual blocks,
ARKit-52, two style axes), exports it with ``--streaming``, and builds an identity model
with the same inputs, outputs and model card (``controls_out = controls``), so the second
run measures the transport's own cost. For each, a relay (:class:`facts.export.live.Relay`
and :func:`~facts.export.live.serve`, as ``facts live`` runs them) runs in its own process,
pinned to one core with one onnxruntime thread, and this process plays the real Live Link
Face sample (resampled to 60 fps) as packets at 60 fps in real time to 127.0.0.1, receiving
the relayed packets on another loopback port. Printed: processing time per frame inside the
relay (decode to encode) and end-to-end latency (send -> relay -> receive), p50/p99/max,
packets lost, and the model / identity ratios. Goals: processing p99 < 2 ms, end to end
p99 < 5 ms.

On a machine busy with other work, end-to-end tails are the scheduler's: ``--realtime``
runs the relay and the receiving thread under ``SCHED_FIFO`` (Linux, as root; what
``chrt -f 10 facts live ...`` gives the real relay), so they are not queued behind other
processes.

``--checkpoint CKPT`` measures a trained StarGAN checkpoint's streaming export instead of the
random paper-size one (for example a recipe G with a causal viseme path, ``net.viseme_causal``,
whose state also carries V's and the map's).

    .venv/bin/python bench/bench_live.py [--seconds 60] [--hidden 256] [--realtime] [--checkpoint CKPT]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import socket
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from onnx import TensorProto, helper

from facts.devkit.tiny_models import make_checkpoint
from facts.export.live import clip_packets, open_socket
from facts.export.model_card import card_from_onnx, embed_card
from facts.export.onnx_export import OPSET, export_onnx
from facts.toolkit.curve_resample import resample_clip
from facts.toolkit.formats import read_clip
from facts.toolkit.livelink_udp import encode

ROOT = Path(__file__).resolve().parents[1]


def identity_model(like: Path, out: Path) -> Path:
    """A streaming model with ``like``'s interface and card that returns its inputs."""
    card = card_from_onnx(like)
    n, c, h = len(card["controls"]), card["style_code_length"], card["hidden"]
    f32 = TensorProto.FLOAT
    graph = helper.make_graph(
        [helper.make_node("Identity", ["controls"], ["controls_out"]),
         helper.make_node("Identity", ["state_in"], ["state_out"])],
        "identity",
        [helper.make_tensor_value_info("controls", f32, ["batch", "frames", n]),
         helper.make_tensor_value_info("style", f32, ["batch", c]),
         helper.make_tensor_value_info("state_in", f32, [1, "batch", h])],
        [helper.make_tensor_value_info("controls_out", f32, ["batch", "frames", n]),
         helper.make_tensor_value_info("state_out", f32, [1, "batch", h])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    out.write_bytes(embed_card(model.SerializeToString(), card))
    return out


def _realtime(on: bool) -> None:
    """Put the calling thread under SCHED_FIFO when ``on``."""
    if on:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))


def _relay_process(model: str, core: int, send_port: int, seconds: float, realtime: bool, conn) -> None:
    """The relay, in its own process on one core: reports its port, then its processing times."""
    os.sched_setaffinity(0, {core})
    _realtime(realtime)
    from facts.export.backends import open_streaming
    from facts.export.live import Relay, serve

    gen = open_streaming(model, threads=1)
    # the first label of every axis (the random model's: emotion=happy, actor=A)
    relay = Relay(gen, {name: labels[0] for name, labels in gen.generator.style_axes})
    sock = open_socket(("127.0.0.1", 0))
    conn.send(sock.getsockname()[1])
    serve(relay, sock, ("127.0.0.1", send_port), duration=seconds)
    conn.send((relay.stats.recent_times(), relay.stats.received, relay.stats.sent))


def measure(model: Path, packets: list, fps: float, seconds: float, core: int, realtime: bool) -> dict:
    """Play ``packets`` at ``fps`` through a relay of ``model``; processing and end-to-end times (s)."""
    receive = open_socket(("127.0.0.1", 0), timeout=0.5)
    ctx = mp.get_context("spawn")
    here, there = ctx.Pipe()
    proc = ctx.Process(target=_relay_process,
                       args=(str(model), core, receive.getsockname()[1], seconds + 8.0, realtime, there))
    proc.start()
    port = here.recv()
    arrived: dict[int, float] = {}
    done = threading.Event()

    def receiver() -> None:
        _realtime(realtime)
        while not done.is_set():
            try:
                data = receive.recv(65536)
            except TimeoutError:
                continue
            t = time.perf_counter()
            # The frame number sits after the version, two length-prefixed strings.
            at = 1 + 4 + int.from_bytes(data[1:5], "big")
            at += 4 + int.from_bytes(data[at:at + 4], "big")
            arrived[int.from_bytes(data[at:at + 4], "big", signed=True)] = t

    thread = threading.Thread(target=receiver, daemon=True)
    thread.start()
    datagrams = [encode(p) for p in packets]
    sent_at = np.zeros(len(datagrams))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        # Warm the relay (session, first calls) with a few frames of another subject.
        for p in clip_packets(read_clip(ROOT / "samples/livelinkface/S07-001.csv"), "warm-up")[:30]:
            s.sendto(encode(p), ("127.0.0.1", port))
            time.sleep(1 / fps)
        time.sleep(0.5)
        arrived.clear()
        start = time.perf_counter()
        for i, d in enumerate(datagrams):
            wait = start + i / fps - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            sent_at[i] = time.perf_counter()
            s.sendto(d, ("127.0.0.1", port))
    time.sleep(0.5)
    done.set()
    thread.join()
    receive.close()
    times, received, sent = here.recv()
    proc.join()
    frames = [p.frame for p in packets]
    e2e = np.array([arrived[f] - t for f, t in zip(frames, sent_at) if f in arrived])
    return {"processing": times[30:], "e2e": e2e, "lost": len(packets) - len(e2e), "received": received - 30}


def _row(name: str, t: np.ndarray) -> str:
    p50, p99 = np.percentile(t, [50, 99]) * 1e3
    return f"{name:28s} p50 {p50:6.3f} ms  p99 {p99:6.3f} ms  max {t.max() * 1e3:7.3f} ms  ({len(t)} frames)"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--hidden", type=int, default=256, help="network width (the paper's: 256)")
    ap.add_argument("--realtime", action="store_true", help="relay and receiver under SCHED_FIFO (root)")
    ap.add_argument("--checkpoint", type=Path, default=None,
                    help="a trained StarGAN checkpoint to export and measure (default: random weights, --hidden)")
    args = ap.parse_args()
    fps = 60.0
    core = sorted(os.sched_getaffinity(0))[-1]
    clip = resample_clip(read_clip(ROOT / "samples/livelinkface/S07-001.csv"), fps)
    n = int(args.seconds * fps)
    reps = -(-n // clip.n_frames)
    values = np.concatenate([clip.values] * reps)[:n]
    take = clip.replace(values=values, extras={})
    packets = clip_packets(take, "bench")
    with tempfile.TemporaryDirectory() as d:
        ckpt = args.checkpoint or make_checkpoint(Path(d) / "g.safetensors", hidden=args.hidden, blocks=2)
        model = export_onnx(ckpt, Path(d) / "stream.onnx", streaming=True).path
        ident = identity_model(model, Path(d) / "identity.onnx")
        what = f"{args.checkpoint}" if args.checkpoint else f"random weights, hidden {args.hidden}"
        print(f"{n} frames ({args.seconds:g} s at {fps:g} fps) over 127.0.0.1; relay pinned to core {core} "
              f"with 1 onnxruntime thread, sender and receiver unpinned; {what}; "
              f"{'SCHED_FIFO' if args.realtime else 'normal priority'}; load average {os.getloadavg()[0]:.1f}")
        results = {name: measure(path, packets, fps, args.seconds, core, args.realtime)
                   for name, path in (("identity", ident), ("generator", model))}
    for name, r in results.items():
        print(f"{name}: {r['received']} received, {r['lost']} lost")
        print("  " + _row("processing (decode->encode)", r["processing"]))
        print("  " + _row("end to end (send->receive)", r["e2e"]))
    g, i = results["generator"], results["identity"]
    for what in ("processing", "e2e"):
        g99, i99 = np.percentile(g[what], 99), np.percentile(i[what], 99)
        print(f"{what}: p99 generator / identity = {g99 * 1e3:.3f} / {i99 * 1e3:.3f} ms = {g99 / i99:.2f}x")
    ok_p = np.percentile(g["processing"], 99) < 2e-3
    ok_e = np.percentile(g["e2e"], 99) < 5e-3
    print(f"goals: processing p99 < 2 ms {'met' if ok_p else 'NOT met'}; end to end p99 < 5 ms "
          f"{'met' if ok_e else 'NOT met'}")


if __name__ == "__main__":
    main()
