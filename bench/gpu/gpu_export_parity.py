"""Export parity on CUDA: a paper-size generator exported to ONNX, run three ways.

Builds a random-weight generator checkpoint (hidden 256, 2 + 2 residual blocks, 52 ARKit
controls), exports it with :func:`facts.export.onnx_export.export_onnx` (which checks CPU
parity itself), then runs the same inputs (batch 8, 300 frames) through the exported graph
in PyTorch on CUDA in fp32, in PyTorch on the CPU, and in onnxruntime with the CUDA execution
provider when this onnxruntime has one (else its CPU provider, and the line says so). Prints
one ``PARITY`` line with the largest absolute differences, for ``bench/gpu/gpu_check.sh``.

    python bench/gpu/gpu_export_parity.py [--device cuda]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch

from facts.export.graph import graph_for
from facts.export.onnx_export import example_inputs, export_onnx
from facts.toolkit.arkit import ARKIT_52
from facts.train.checkpoint import DataInfo, load_checkpoint, save_checkpoint
from facts.train.networks import Generator, NetSpec


def make_generator_checkpoint(path: Path) -> Path:
    """A random paper-size generator with plausible ARKit statistics."""
    torch.manual_seed(0)
    n = len(ARKIT_52)
    rng = np.random.default_rng(0)
    info = DataInfo(controls=tuple(ARKIT_52), rig="arkit", fps=60.0, style_axes=(("emotion", ("a", "b", "c")),),
                    mean=rng.uniform(0.1, 0.3, n).astype(np.float32), std=rng.uniform(0.05, 0.2, n).astype(np.float32),
                    minimum=np.zeros(n, np.float32), maximum=np.ones(n, np.float32), fingerprint="gpu-check")
    g = Generator(NetSpec("generator", n, (3,), hidden=256))
    return save_checkpoint(path, "stargan", {"generator": g}, info, {"gpu_check": True}, step=0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda")
    args = ap.parse_args()
    import onnxruntime as ort

    with tempfile.TemporaryDirectory() as tmp:
        ckpt_path = make_generator_checkpoint(Path(tmp) / "g.safetensors")
        result = export_onnx(ckpt_path, Path(tmp) / "g.onnx")
        ckpt = load_checkpoint(ckpt_path)
        graph, io_ = graph_for(ckpt, "generator")
        feeds = example_inputs(ckpt, io_, 8, 300, seed=5)
        with torch.no_grad():
            cpu = graph.eval()(*(torch.from_numpy(feeds[k]) for k in io_.inputs)).numpy()
            dev = graph.to(args.device)(*(torch.from_numpy(feeds[k]).to(args.device) for k in io_.inputs)).cpu().numpy()
        wanted = ["CUDAExecutionProvider"] if "CUDAExecutionProvider" in ort.get_available_providers() else []
        sess = ort.InferenceSession(str(result.path), providers=[*wanted, "CPUExecutionProvider"])
        got = sess.run(["controls_out"], feeds)[0]
        provider = sess.get_providers()[0]
        print(f"PARITY provider={provider} torch_{args.device}_vs_onnxruntime={np.abs(got - dev).max():.2e} "
              f"torch_{args.device}_vs_torch_cpu={np.abs(dev - cpu).max():.2e} "
              f"export_cpu_parity={result.card['parity']['max_abs_error']:.2e}", flush=True)


if __name__ == "__main__":
    main()
