"""Generator throughput: onnxruntime vs PyTorch on one CPU core, and streaming latency.

Builds a random-weight generator of the paper's size (hidden 256, 2+2 residual blocks,
ARKit-52, two style axes), exports it offline and streaming, and times a 60-second take at
60 fps (3600 frames) through each backend with one thread, then the streaming export fed
1 and 10 frames per call. Prints frames per second, the real-time factor against 60 fps,
and the ratio between backends. Goals: offline >= 2000x real time, streaming < 1 ms/frame.

    .venv/bin/python bench/bench_transfer.py [--repeats 5] [--hidden 256]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from facts.devkit.tiny_models import make_checkpoint
from facts.export.graph import graph_for
from facts.export.onnx_export import example_inputs, export_onnx
from facts.train.checkpoint import load_checkpoint


def _best(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--hidden", type=int, default=256, help="network width (the paper's: 256)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    frames = int(args.seconds * 60)
    with tempfile.TemporaryDirectory() as d:
        ckpt_path = make_checkpoint(Path(d) / "g.safetensors", hidden=args.hidden, blocks=2)
        off = export_onnx(ckpt_path, Path(d) / "g.onnx").path
        st = export_onnx(ckpt_path, Path(d) / "s.onnx", streaming=True).path
        ckpt = load_checkpoint(ckpt_path)
        graph, io_ = graph_for(ckpt, "generator")
        feeds = example_inputs(ckpt, io_, 1, frames)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        sess = ort.InferenceSession(str(off), opts, providers=["CPUExecutionProvider"])
        t_ort = _best(lambda: sess.run(["controls_out"], feeds), args.repeats)
        x, s = torch.from_numpy(feeds["controls"]), torch.from_numpy(feeds["style"])
        with torch.no_grad():
            t_torch = _best(lambda: graph(x, s), args.repeats)
        print(f"offline, {frames} frames ({args.seconds:g} s at 60 fps), 1 thread, hidden {args.hidden}:")
        for name, t in (("onnxruntime", t_ort), ("torch", t_torch)):
            print(f"  {name:12s} {t * 1e3:8.1f} ms  {frames / t:10.0f} frames/s  {frames / t / 60:7.0f}x real time")
        print(f"  torch / onnxruntime time ratio: {t_torch / t_ort:.2f}")
        ssess = ort.InferenceSession(str(st), opts, providers=["CPUExecutionProvider"])
        print("streaming export, per call (state carried):")
        for chunk in (1, 10):
            state = np.zeros((1, 1, args.hidden), np.float32)
            n_calls = 600 // chunk
            piece = feeds["controls"][:, :chunk]

            def stream() -> None:
                nonlocal state
                for _ in range(n_calls):
                    _, state = ssess.run(["controls_out", "state_out"],
                                         {"controls": piece, "style": feeds["style"], "state_in": state})
            t = _best(stream, 3) / n_calls
            print(f"  {chunk:2d}-frame chunks: {t * 1e3:.3f} ms per call, {t * 1e3 / chunk:.3f} ms per frame")


if __name__ == "__main__":
    main()
