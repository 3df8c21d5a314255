"""Export a local Hugging Face ``Wav2Vec2ForCTC`` folder to an ONNX phoneme recogniser.

:func:`export_wav2vec2_ctc` loads the model from a local folder only (nothing is
downloaded), exports it with ``torch.onnx.export`` (TorchScript exporter, opset 17, input
``input_values`` ``[batch, samples]``, output ``logits`` ``[batch, frames, V]``, batch and
length dynamic), checks onnxruntime against PyTorch at two lengths other than the export
example, and only then renames the file into place and writes ``vocab.json`` beside it (the
folder's own ``vocab.json`` when it has one, else the bundled default inventory).

Needs the optional ``transformers`` package (``pip install 'facts[export]'``): without it,
:class:`~facts.toolkit.errors.MissingDependencyError`. Other problems (not a model folder,
vocabulary size mismatch, parity failure, existing output) raise
:class:`~facts.toolkit.errors.FactsError`.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FactsError, MissingDependencyError

from .frame_align import n_recogniser_frames
from .inventory import VOCAB_NAME, Inventory, load_inventory
from .recogniser import INPUT, OUTPUT

OPSET = 17
EXAMPLE_SAMPLES = 16000
CHECK_SAMPLES = (12345, 40000)


@dataclass(frozen=True)
class ExportReport:
    """What was written and how closely onnxruntime matched PyTorch."""

    model: Path
    vocab: Path
    vocab_size: int
    max_abs_diff: float
    tolerance: float
    checked_samples: tuple[int, ...]


def _load_model(hf_dir: Path):
    try:
        import transformers
    except ImportError:
        raise MissingDependencyError("transformers", "exporting a Hugging Face model", "export") from None
    if not (hf_dir / "config.json").is_file():
        raise FactsError(f"{hf_dir}: not a Hugging Face model folder (no config.json)")
    try:
        # The folder's own files only (local_files_only=True): nothing is ever downloaded. We keep
        # from_pretrained rather than loading the state dict by hand because it also converts
        # older checkpoints' weight-norm names (pos_conv_embed weight_g/weight_v).
        model = transformers.Wav2Vec2ForCTC.from_pretrained(str(hf_dir), local_files_only=True)
    except Exception as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise FactsError(f"{hf_dir}: cannot load a Wav2Vec2ForCTC model from the folder's own files "
                         f"(nothing is downloaded; it needs config.json and the weights) ({first})") from None
    return model.eval()


def _vocabulary(hf_dir: Path, vocab_size: int) -> Inventory:
    own = hf_dir / VOCAB_NAME
    inv = load_inventory(own if own.is_file() else None)
    if len(inv) != vocab_size:
        raise FactsError(
            f"{hf_dir}: the model has {vocab_size} outputs but the vocabulary "
            f"({inv.source}) has {len(inv)} tokens"
        )
    return inv


def _export(model, path: Path, example_samples: int) -> None:
    import torch

    class Logits(torch.nn.Module):
        def __init__(self, inner: torch.nn.Module) -> None:
            super().__init__()
            self.inner = inner

        def forward(self, input_values: torch.Tensor) -> torch.Tensor:
            return self.inner(input_values).logits

    example = torch.randn(1, example_samples, generator=torch.Generator().manual_seed(0))
    # The exporter restores the wrapper's training flag afterwards, recursively: a wrapper
    # left in training mode would switch dropout on in the model for the parity check.
    wrapper = Logits(model).eval()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            wrapper,
            (example,),
            str(path),
            dynamo=False,
            opset_version=OPSET,
            input_names=[INPUT],
            output_names=[OUTPUT],
            dynamic_axes={INPUT: {0: "batch", 1: "samples"}, OUTPUT: {0: "batch", 1: "frames"}},
        )
    model.eval()


def _parity(model, path: Path, lengths: tuple[int, ...]) -> tuple[float, float]:
    """Largest |onnx - torch| logit difference over ``lengths``, and the tolerance applied."""
    import onnxruntime as ort
    import torch

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    worst, tol = 0.0, 0.0
    for n in lengths:
        x = rng.standard_normal((1, n)).astype(np.float32)
        with torch.no_grad():
            ref = model(torch.from_numpy(x)).logits.numpy()
        got = sess.run([OUTPUT], {INPUT: x})[0]
        if got.shape != ref.shape or got.shape[1] != n_recogniser_frames(n):
            raise FactsError(f"{path}: parity check at {n} samples: onnx gives {got.shape}, torch {ref.shape}")
        diff = float(np.max(np.abs(got - ref)))
        allowed = 1e-3 * max(1.0, float(np.max(np.abs(ref))))
        if diff > allowed:
            raise FactsError(f"parity check failed at {n} samples: max |onnx - torch| = {diff:.3g} > {allowed:.3g}")
        worst, tol = max(worst, diff), max(tol, allowed)
    return worst, tol


def export_wav2vec2_ctc(
    hf_dir: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    example_samples: int = EXAMPLE_SAMPLES,
    check_samples: tuple[int, ...] = CHECK_SAMPLES,
) -> ExportReport:
    """Export ``hf_dir`` to ``out`` (+ ``vocab.json`` beside it); see the module docstring."""
    hf_dir, out = Path(hf_dir), Path(out)
    if example_samples in check_samples:
        raise FactsError("the parity lengths must differ from the export example length")
    vocab_path = out.parent / VOCAB_NAME
    if not overwrite:
        for p in (out, vocab_path):
            if p.exists():
                raise FactsError(f"{p}: already exists (pass --force to replace it)")
    if not hf_dir.is_dir():
        raise FactsError(f"{hf_dir}: no such folder")
    model = _load_model(hf_dir)
    inv = _vocabulary(hf_dir, int(model.config.vocab_size))
    with atomic_file(out) as tmp_model, atomic_file(vocab_path) as tmp_vocab:
        _export(model, tmp_model, example_samples)
        diff, tol = _parity(model, tmp_model, tuple(check_samples))
        tmp_vocab.write_text(
            json.dumps({t: i for i, t in enumerate(inv.tokens)}, ensure_ascii=False, indent=1) + "\n", encoding="utf-8"
        )
    return ExportReport(out, vocab_path, len(inv), diff, tol, tuple(check_samples))
