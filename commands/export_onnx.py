"""``facts export-onnx``: a checkpoint's network as a versioned, parity-checked ONNX model."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "export-onnx"
HELP = "export a trained network to ONNX (onnxruntime, Unreal NNE) with its model card"
DESCRIPTION = """\
Export a trained network to ONNX (opset 17, dynamic batch and frame axes). Inputs are the
rig's RAW control values: normalisation, de-normalisation and clamping to the training range
are inside the graph. Before anything is written, the model is run in onnxruntime against
PyTorch (30 and 1000 frames, batch 1 and 3; tolerance 1e-4).

Each export gets the next version: -o exports/happy.onnx writes exports/happy.v1.onnx and
exports/happy.v1.json (the model card: controls in order, style code layout, fps, checkpoint
hash, parity error), then happy.v2.onnx on the next export. The card is also embedded in the
ONNX metadata_props.

  generator         inputs controls [B,T,N], style [B,C]; output controls_out [B,T,N]
  viseme            input controls; output viseme_logits [B,T,16]
  style-classifier  input controls; output style_logits [B,C]
  --streaming       adds state_in / state_out [1,B,H] (GRU state) to feed a few frames at a time;
                    H is the card's "hidden" (a causal viseme path, net.viseme_causal, adds V's
                    state and its last viseme probabilities to it); a G that reads frames ahead
                    (net.viseme_path without net.viseme_causal) is refused
  --keep-jitter     a generator on the statistics (net.base) gives back the input's
                    frame-to-frame jitter at transfer (net.keep_jitter), whatever it was trained
                    with: the key acts at transfer time only, so no retraining; over the whole
                    take by default (each control's share stays the style's), --keep-jitter
                    control for every control's own jitter (net.jitter_scope), --keep-jitter off
                    for the jitter as G makes it (real-takes.toml keeps it over the take)

examples:
  facts export-onnx runs/stargan/best.safetensors -o exports/stargan.onnx
  facts export-onnx runs/stargan/best.safetensors -o exports/stream.onnx --streaming
  facts export-onnx runs/real/final.safetensors -o exports/real-crisp.onnx --keep-jitter control
  facts export-onnx runs/viseme/best.safetensors -o exports/viseme.onnx --what viseme
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", type=Path, help="a facts checkpoint (.safetensors)")
    p.add_argument("-o", "--out", type=Path, required=True, help="output .onnx (a version is added to the name)")
    p.add_argument("--what", choices=("generator", "viseme", "style-classifier"), default=None,
                   help="which network (default: the checkpoint's own: generator for a stargan run)")
    p.add_argument("--streaming", action="store_true", help="GRU state as explicit input and output")
    p.add_argument("--force", action="store_true", help="replace an explicitly versioned output that exists")
    p.add_argument("--keep-jitter", nargs="?", const="take", default=None, choices=("take", "control", "off"),
                   metavar="SCOPE", help="a generator on the statistics keeps the input's jitter (net.keep_jitter) "
                   "over the take (the default), per control (net.jitter_scope), or off")


def _jitter_note(card: dict) -> str:
    from facts.export.model_card import jitter_scope

    scope = jitter_scope(card)
    return "" if scope is None else f", jitter kept {'over the take' if scope == 'take' else 'per control'}"


def run(args: argparse.Namespace) -> int:
    from facts.export.onnx_export import export_onnx
    from facts.train.checkpoint import read_header

    what = args.what or {"stargan": "generator", "viseme": "viseme", "style": "style-classifier"}[
        read_header(args.checkpoint)["kind"]]
    res = export_onnx(args.checkpoint, args.out, what=what, streaming=args.streaming, force=args.force,
                      keep_jitter=args.keep_jitter)
    par = res.card["parity"]
    print(f"wrote {res.path} (export version {res.card['export_version']}, {what}"
          f"{', streaming' if args.streaming else ''}{_jitter_note(res.card)})")
    print(f"      {res.card_path} (model card)")
    print(f"parity vs PyTorch: max |error| {par['max_abs_error']:.2e} over "
          + ", ".join(f"{c['batch']}x{c['frames']}" for c in par["cases"]) + f" (tolerance {par['tolerance']:g})")
    return 0
