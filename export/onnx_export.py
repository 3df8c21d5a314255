"""Checkpoints to ONNX: export, parity check against PyTorch, model card, versioned name.

:func:`export_onnx` traces the export wrapper (:mod:`facts.export.graph`) with the
TorchScript-based exporter (``dynamo=False``: the dynamo exporter bakes a GRU's example
length into the output shape) at opset :data:`OPSET` with dynamic batch and frame axes,
then runs the ONNX model in onnxruntime against PyTorch for every case in
:data:`PARITY_CASES` (frames 30 and 1000, batch 1 and 3; a streaming export two chunks in a
row, the second from each side's own state). Only when the largest difference
is within :data:`PARITY_TOLERANCE` is the model written, with its card inside and beside it:
both appear together or neither does (:func:`facts.toolkit.atomic.atomic_files`), so a full
disk never leaves a model without its card.

Versions: ``-o exports/happy.onnx`` writes ``exports/happy.v<N>.onnx`` and
``exports/happy.v<N>.json`` with ``N`` one more than the highest version already there, so
an export never replaces another. Naming a version explicitly (``happy.v2.onnx``) that
exists is refused unless ``force``. The version is reserved (exclusive create) before the
slow parity check, so concurrent exports never pick the same one.

``keep_jitter`` (:func:`with_jitter_keeping`, ``--keep-jitter``) exports a generator on the
statistics with ``net.keep_jitter`` over the take, per control or off, whatever it was trained
with: the option acts at transfer time only, so the same weights give every export. Raises
:class:`~facts.toolkit.errors.FactsError`.
"""

from __future__ import annotations

import io
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from facts.toolkit.atomic import atomic_files, reserve_name
from facts.toolkit.errors import FactsError
from facts.toolkit.hashing import file_sha256
from facts.train.checkpoint import Checkpoint, load_checkpoint
from facts.train.statistics_path import jitter_band

from .graph import GraphIO, graph_for
from .model_card import JITTER_SCOPES, build_card, card_text, embed_card, needs_source, sealed_card
from .versions import parse_version, versions_of

OPSET = 17
PARITY_TOLERANCE = 1e-4
PARITY_CASES: tuple[tuple[int, int], ...] = ((1, 30), (3, 30), (1, 1000), (3, 1000))


@dataclass(frozen=True)
class ExportResult:
    """Where an export went and what its card says."""

    path: Path
    card_path: Path
    card: dict[str, Any]


def example_inputs(ckpt: Checkpoint, io_: GraphIO, batch: int, frames: int, seed: int = 0,
                   state_size: int | None = None) -> dict[str, np.ndarray]:
    """Plausible inputs: controls uniform in each control's training range, one-hot styles, and a
    random streaming state of ``state_size`` numbers per take (default: the network's hidden size)."""
    rng = np.random.default_rng(seed)
    lo, hi = ckpt.data.minimum, ckpt.data.maximum
    feeds: dict[str, np.ndarray] = {
        "controls": (lo + (hi - lo) * rng.random((batch, frames, len(lo)))).astype(np.float32)
    }
    if "style" in io_.inputs:
        # A generator on a statistical base reads the take's own code before the target's.
        sizes = list(ckpt.data.axis_sizes) * (2 if needs_source(ckpt) else 1)
        blocks = [np.eye(n, dtype=np.float32)[rng.integers(0, n, batch)] for n in sizes]
        feeds["style"] = np.concatenate(blocks, axis=1)
    if "state_in" in io_.inputs:
        hidden = state_size or next(iter(ckpt.specs.values())).hidden
        feeds["state_in"] = (0.1 * rng.standard_normal((1, batch, hidden))).astype(np.float32)
    return feeds


def to_onnx_bytes(graph: nn.Module, io_: GraphIO, example: dict[str, np.ndarray]) -> bytes:
    """Export ``graph`` to ONNX (opset 17, dynamic batch/frames) in memory."""
    axes: dict[str, dict[int, str]] = {}
    for name in io_.inputs + io_.outputs:
        if name in ("state_in", "state_out"):
            axes[name] = {1: "batch"}
        elif name in ("style", "style_logits"):
            axes[name] = {0: "batch"}
        else:
            axes[name] = {0: "batch", 1: "frames"}
    buf = io.BytesIO()
    args = tuple(torch.from_numpy(example[n]) for n in io_.inputs)
    with warnings.catch_warnings():
        # The exporter warns that a batch-first GRU with dynamic batch may be traced with
        # the example batch; parity at other batch sizes below proves it is not.
        warnings.simplefilter("ignore")
        torch.onnx.export(
            graph.eval(), args, buf, dynamo=False, opset_version=OPSET,
            input_names=list(io_.inputs), output_names=list(io_.outputs), dynamic_axes=axes,
        )
    return buf.getvalue()


def check_parity(graph: nn.Module, io_: GraphIO, model_bytes: bytes, ckpt: Checkpoint) -> dict[str, Any]:
    """Largest |onnxruntime - PyTorch| for each case of :data:`PARITY_CASES`."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    sess = ort.InferenceSession(model_bytes, opts, providers=["CPUExecutionProvider"])
    cases = []
    streaming = "state_in" in io_.inputs
    for k, (batch, frames) in enumerate(PARITY_CASES):
        feeds = example_inputs(ckpt, io_, batch, frames, seed=1 + k, state_size=graph.hidden)
        err, ours, theirs = 0.0, dict(feeds), dict(feeds)
        # A streaming graph runs a second chunk from each side's own state_out, so whatever the
        # state carries (a causal viseme path's history too) is compared as a stream uses it.
        for _ in range(2 if streaming else 1):
            with torch.no_grad():
                ref = graph(*(torch.from_numpy(ours[n]) for n in io_.inputs))
            refs = [r.numpy() for r in (ref if isinstance(ref, tuple) else (ref,))]
            got = sess.run(list(io_.outputs), theirs)
            err = max(err, *(float(np.max(np.abs(g - r))) for g, r in zip(got, refs)))
            if streaming:
                ours["state_in"], theirs["state_in"] = refs[-1], got[-1]
        cases.append({"batch": batch, "frames": frames, "chunks": 2 if streaming else 1, "max_abs_error": err})
    return {
        "tolerance": PARITY_TOLERANCE,
        "max_abs_error": max(c["max_abs_error"] for c in cases),
        "cases": cases,
    }


@contextmanager
def claim_versioned_path(out: Path, force: bool) -> Iterator[tuple[Path, int]]:
    """The file an export to ``out`` writes and its version (see the module doc), reserved
    for the block (:func:`facts.toolkit.atomic.reserve_name`), so a concurrent export of the
    same name takes the next version instead of the same one."""
    out = Path(out)
    if out.suffix.lower() != ".onnx":
        raise FactsError(f"{out}: the output must end in .onnx")
    given = parse_version(out)
    if given:
        if out.exists() and not force:
            raise FactsError(f"{out}: already exists; pass --force to replace it, or omit the version to get a new one")
        with reserve_name(out) as ok:
            if not ok and not (force and out.exists()):
                raise FactsError(f"{out}: another export is writing it now")
            yield out, given[1]
        return
    n = max((v for v, _ in versions_of(out)), default=0) + 1
    while True:
        candidate = out.with_name(f"{out.stem}.v{n}.onnx")
        with reserve_name(candidate) as ok:
            if ok:
                yield candidate, n
                return
        n += 1


#: What ``--keep-jitter`` takes: a scope of :data:`JITTER_SCOPES`, or ``off`` (the jitter as G makes it).
JITTER_KEEPING = (*JITTER_SCOPES, "off")


def with_jitter_keeping(ckpt: Checkpoint, scope: str = "take") -> Checkpoint:
    """``ckpt`` with its generator giving back the input's jitter at transfer over ``scope``, ``take``
    or ``control``, or with ``off`` not at all (``net.keep_jitter`` and ``net.jitter_scope``, which
    act in evaluation mode only, so they need no training)."""
    if scope not in JITTER_KEEPING:
        raise FactsError(f"unknown jitter scope {scope!r}; known: {', '.join(JITTER_KEEPING)}")
    spec = ckpt.specs.get("generator") if ckpt.kind == "stargan" else None
    if spec is None or not spec.generator.base:
        raise FactsError(f"{ckpt.path}: --keep-jitter is for a generator on the statistics (net.base = moments, "
                         "as recipes/real-takes.toml trains)")
    band = 0 if scope == "off" else jitter_band(ckpt.data.fps)
    weights = tuple(float(v) for v in ckpt.data.std) if scope == "take" else ()
    # every generator part: the trained one and its weight average (the one exported when there is one)
    specs = {part: replace(s, generator=replace(s.generator, keep_jitter=band, jitter_weights=weights))
             if s.kind == "generator" else s for part, s in ckpt.specs.items()}
    return replace(ckpt, specs=specs)


def export_onnx(
    ckpt_path: str | Path,
    out: str | Path,
    what: str = "generator",
    streaming: bool = False,
    force: bool = False,
    keep_jitter: str | None = None,
) -> ExportResult:
    """Export one network of a checkpoint to a versioned, parity-checked ONNX file; ``keep_jitter``
    (``take``, ``control`` or ``off``): a generator on the statistics keeps the input's jitter over
    it, or does not, whatever it was trained with (:func:`with_jitter_keeping`)."""
    ckpt = load_checkpoint(ckpt_path)
    if keep_jitter:
        if what != "generator":
            raise FactsError(f"--keep-jitter applies to a generator, not a {what} export")
        ckpt = with_jitter_keeping(ckpt, keep_jitter)
    graph, io_ = graph_for(ckpt, what, streaming)
    with claim_versioned_path(Path(out), force) as (path, version):
        model_bytes = to_onnx_bytes(graph, io_, example_inputs(ckpt, io_, 2, 30, state_size=graph.hidden))
        parity = check_parity(graph, io_, model_bytes, ckpt)
        if not parity["max_abs_error"] <= PARITY_TOLERANCE:
            worst = max(parity["cases"], key=lambda c: c["max_abs_error"])
            raise FactsError(
                f"{path}: not written: ONNX output differs from PyTorch by {worst['max_abs_error']:.3g} "
                f"(batch {worst['batch']}, {worst['frames']} frames; tolerance {PARITY_TOLERANCE:g})"
            )
        card = sealed_card(model_bytes, build_card(ckpt, file_sha256(ckpt.path), what, streaming, io_.inputs,
                                                   io_.outputs, version, parity, graph.hidden))
        card_path = path.with_suffix(".json")
        with atomic_files(path, card_path) as (tmp_model, tmp_card):
            tmp_model.write_bytes(embed_card(model_bytes, card))
            tmp_card.write_text(card_text(card), encoding="utf-8")
    return ExportResult(path, card_path, card)
