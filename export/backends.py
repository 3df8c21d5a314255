"""One interface over the two ways a generator runs: onnxruntime and PyTorch.

:func:`open_generator` takes an exported ``.onnx`` (with its facts model card) or a training
checkpoint (``.safetensors``). ``backend="onnx"`` (the default) runs onnxruntime; given a
checkpoint it exports the graph in memory first, so what runs is what an engine would run.
``backend="torch"`` runs the checkpoint's network in PyTorch. Either way
:meth:`Generator.run` maps raw controls ``[B, T, N]`` and style codes ``[B, C]`` to raw
controls. :func:`open_streaming` opens a ``--streaming`` export as a
:class:`StreamingGenerator` whose :meth:`~StreamingGenerator.step` carries the GRU state
between calls (what ``facts live`` runs frame by frame). Raises
:class:`~facts.toolkit.errors.FactsError` for a model that is not ours, a non-generator model,
an ONNX file with the torch backend, an export without (or, for :func:`open_generator`, with)
streaming state, or non-finite output (a damaged model: the input is checked to be finite
before it gets here). An export's card is checked (fields and hash,
:func:`facts.export.model_card.read_onnx`) and so is its graph against the card: the inputs
and outputs it must have, with the widths the card gives. onnxruntime's own refusals (a
model it cannot load, a run that fails, an allocation it cannot make) become one line naming
the model and onnxruntime's reason, and an output of another shape than the input (a graph
that broadcasts one frame over all) is refused rather than written.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from facts.toolkit.errors import FactsError, FormatError

from .model_card import check_card, style_width
from .versions import check_model_file

BACKENDS = ("onnx", "torch")


@dataclass(frozen=True)
class Generator:
    """A runnable generator and the contract from its card."""

    source: Path
    backend: str
    controls: tuple[str, ...]
    rig: str
    fps: float
    style_axes: list[tuple[str, tuple[str, ...]]]
    _run: Callable[[np.ndarray, np.ndarray], np.ndarray] = field(repr=False)
    needs_source: bool = False
    """Whether ``style`` holds the take's own code before the target's (card ``style_input``)."""
    closures: dict[str, Any] | None = None
    """How the model keeps closed lips closed itself (card ``closures``: ``take_quantile`` and
    ``controls``), or None when it does not (or its card, of version 2, does not say)."""

    def run(self, controls: np.ndarray, style: np.ndarray) -> np.ndarray:
        """Transfer raw ``controls [B, T, N]`` to the styles ``style [B, C]`` (``[B, 2C]``: source, target)."""
        controls = np.ascontiguousarray(controls, np.float32)
        out = np.asarray(self._run(controls, np.ascontiguousarray(style, np.float32)))
        if out.shape != controls.shape:
            raise FactsError(f"{self.source}: the model gives output of shape {list(out.shape)} for input of shape "
                             f"{list(controls.shape)}: not a working facts generator (damaged or edited?)")
        if np.isfinite(controls).all() and not np.isfinite(out).all():
            raise FactsError(f"{self.source}: the model gives non-finite output (NaN or infinite) for finite input: "
                             "a damaged model; re-export it or use another checkpoint")
        return out


def _session(model: Any, threads: int | None):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.log_severity_level = 4  # its errors come back as exceptions, one line each; never on stderr too
    if threads:
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
    return ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])


def ort_reason(e: Exception) -> str:
    """onnxruntime's message for ``e`` on one line, without its ``[ONNXRuntimeError] : 1 : FAIL :`` prefix."""
    text = " ".join(str(e).split())
    text = re.sub(r"^\[ONNXRuntimeError\]\s*:\s*\d+\s*:\s*\w+\s*:\s*", "", text)
    # Its source file, line and C++ signature say nothing to a user.
    text = re.sub(r"\S*onnxruntime_src/\S+:\d+\s+(?:[\w:<>*&, ]+\([^)]*\)(?:\s*const)?\s*)?", "", text)
    text = text or type(e).__name__
    return text if len(text) <= 240 else text[:237] + "..."


_OFFLINE_IO = (("controls", "style"), ("controls_out",))
_STREAMING_IO = (("controls", "style", "state_in"), ("controls_out", "state_out"))


def _onnx_model(path: Path, threads: int | None, streaming: bool) -> tuple[Any, dict[str, Any]]:
    """An onnxruntime session of generator export ``path`` and its checked card; the export
    must be ``streaming`` or not, and its graph must have the inputs and outputs that go with
    it, with the widths the card gives."""
    from .model_card import read_onnx

    data, card = read_onnx(path)
    _check_generator(path, card)
    if bool(card["streaming"]) != streaming:
        raise FactsError(f"{path}: a streaming export; transfer takes the offline export" if not streaming else
                         f"{path}: an offline export without GRU state; export it again with "
                         "facts export-onnx CKPT -o stream.onnx --streaming")
    inputs, outputs = _STREAMING_IO if streaming else _OFFLINE_IO
    try:
        sess = _session(data, threads)
    except Exception as e:  # onnxruntime raises its own exception types for unreadable models
        raise FormatError(path, f"onnxruntime cannot load it: {ort_reason(e)}") from None
    widths = {"controls": len(card["controls"]), "controls_out": len(card["controls"]),
              "style": style_width(card), "state_in": card["hidden"], "state_out": card["hidden"]}
    have = {a.name: a.shape for a in [*sess.get_inputs(), *sess.get_outputs()]}
    for name in (*inputs, *outputs):
        if name not in have:
            raise FormatError(path, f"the model has no {name!r} {'input' if name in inputs else 'output'}: not a "
                              "facts generator export (damaged or edited?)")
        last = have[name][-1] if have[name] else None
        if isinstance(last, int) and last != widths[name]:
            raise FormatError(path, f"the model's {name!r} holds {last} values per frame but its card says "
                              f"{widths[name]}: the card does not belong to this graph")
    return sess, card


def _ort_run(source: Path, sess: Any, outputs: list[str], feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
    """``sess.run``, its failures one line naming the model."""
    try:
        return sess.run(outputs, feeds)
    except Exception as e:  # onnxruntime raises its own exception types (Fail, RuntimeException, ...)
        raise FactsError(f"{source}: onnxruntime cannot run the model: {ort_reason(e)}") from None


def _check_generator(source: Path, card: dict[str, Any]) -> None:
    check_card(card, source)
    if card["what"] != "generator":
        raise FactsError(f"{source}: a {card['what']} model, not a generator; transfer needs a generator")


def _from_card(source: Path, backend: str, card: dict[str, Any], run) -> Generator:
    _check_generator(source, card)
    axes = [(a["name"], tuple(a["labels"])) for a in card["style_axes"]]
    return Generator(source, backend, tuple(card["controls"]), card["rig"], float(card["fps"]), axes, run,
                     card.get("style_input") == "source+target", card.get("closures"))


def open_generator(path: str | Path, backend: str = "onnx", threads: int | None = None) -> Generator:
    """Open an ONNX export or a StarGAN checkpoint as a :class:`Generator`."""
    path = Path(path)
    if backend not in BACKENDS:
        raise FactsError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    check_model_file(path)
    if path.suffix.lower() == ".onnx":
        if backend == "torch":
            raise FactsError(f"{path}: the torch backend needs a training checkpoint (.safetensors), not an ONNX file")
        sess, card = _onnx_model(path, threads, streaming=False)
        return _from_card(path, "onnx", card,
                          lambda x, s: _ort_run(path, sess, ["controls_out"], {"controls": x, "style": s})[0])
    return _from_checkpoint(path, backend, threads)


def _from_checkpoint(path: Path, backend: str, threads: int | None) -> Generator:
    import torch

    from facts.train.checkpoint import load_checkpoint

    from .graph import graph_for
    from .model_card import build_card
    from .onnx_export import example_inputs, to_onnx_bytes

    ckpt = load_checkpoint(path)
    graph, io_ = graph_for(ckpt, "generator")
    card = build_card(ckpt, "", "generator", False, io_.inputs, io_.outputs, 0, None, graph.hidden)
    if backend == "torch":
        def run(x: np.ndarray, s: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                # torch.tensor copies: the caller's array may be read-only (a memory-mapped dataset).
                return graph(torch.tensor(x), torch.tensor(s)).numpy()
        return _from_card(path, "torch", card, run)
    sess = _session(to_onnx_bytes(graph, io_, example_inputs(ckpt, io_, 1, 30)), threads)
    return _from_card(path, "onnx", card,
                      lambda x, s: _ort_run(path, sess, ["controls_out"], {"controls": x, "style": s})[0])


@dataclass(frozen=True)
class StreamingGenerator:
    """A streaming generator export: its contract, and a step that carries the GRU state.

    ``generator.run`` is one pass from a zero state, the same as the offline export.
    """

    generator: Generator
    hidden: int
    _step: Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] = field(repr=False)

    def zero_state(self, batch: int = 1) -> np.ndarray:
        """The state to start from: float32 zeros ``[1, batch, hidden]``."""
        return np.zeros((1, batch, self.hidden), np.float32)

    def step(self, controls: np.ndarray, style: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw ``controls [B, T, N]``, style ``[B, C]``, ``state [1, B, H]`` -> (controls out, next state)."""
        return self._step(controls, style, state)


def open_streaming(path: str | Path, threads: int | None = None) -> StreamingGenerator:
    """Open an ONNX export made with ``facts export-onnx --streaming``."""
    path = Path(path)
    check_model_file(path)
    if path.suffix.lower() != ".onnx":
        raise FactsError(f"{path}: needs a streaming ONNX export (facts export-onnx CKPT -o stream.onnx --streaming)")
    sess, card = _onnx_model(path, threads, streaming=True)
    outputs = list(_STREAMING_IO[1])

    def step(x: np.ndarray, s: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        y, h2 = _ort_run(path, sess, outputs, {"controls": x, "style": s, "state_in": h})
        return y, h2

    hidden = int(card["hidden"])

    def run(x: np.ndarray, s: np.ndarray) -> np.ndarray:
        return step(x, s, np.zeros((1, x.shape[0], hidden), np.float32))[0]

    return StreamingGenerator(_from_card(path, "onnx", card, run), hidden, step)
