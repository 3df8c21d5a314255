"""``facts export-phoneme-model``: a local Hugging Face Wav2Vec2ForCTC folder to ONNX."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "export-phoneme-model"
HELP = "convert a local Hugging Face Wav2Vec2ForCTC folder to an ONNX phoneme recogniser"
DESCRIPTION = """\
Convert a Hugging Face Wav2Vec2ForCTC folder already on disk (config.json plus weights, e.g.
a copy of facebook/wav2vec2-xlsr-53-espeak-cv-ft) into one ONNX file that `facts align
--model` runs. Nothing is downloaded. The export has input `input_values` [batch, samples]
and output `logits` [batch, frames, vocabulary] with batch and length dynamic; before it is
renamed into place, onnxruntime is checked against PyTorch at two audio lengths other than
the export example. vocab.json is written beside the model: the folder's own vocab.json if
it has one, else the bundled 392-token espeak inventory.

Needs the optional `transformers` package: pip install 'facts[export]'.

example:
  facts export-phoneme-model ~/models/wav2vec2-xlsr-53-espeak-cv-ft -o models/phonemes.onnx
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("hf_dir", type=Path, metavar="HF_DIR", help="local Hugging Face model folder")
    p.add_argument("-o", "--output", type=Path, required=True, help="the .onnx file to write")
    p.add_argument("--force", action="store_true", help="replace an existing model and vocab.json")


def run(args: argparse.Namespace) -> int:
    from facts.phonemes.hf_export import export_wav2vec2_ctc

    report = export_wav2vec2_ctc(args.hf_dir, args.output, overwrite=args.force)
    lengths = ", ".join(str(n) for n in report.checked_samples)
    print(f"wrote {report.model} and {report.vocab} ({report.vocab_size} tokens)")
    print(f"parity with PyTorch at {lengths} samples: max |diff| {report.max_abs_diff:.2e} "
          f"(allowed {report.tolerance:.1e})")
    return 0
