"""The phoneme recogniser: any ONNX export of a wav2vec2-style CTC model, run in chunks.

Contract (checked when the model is loaded; that of the public wav2vec2 espeak CTC models): one input
``input_values`` float32 ``[batch, samples]`` of 16 kHz mono audio normalised per utterance,
one output ``logits`` float32 ``[batch, frames, V]`` with ``V`` the vocabulary size and
``frames = floor((samples - 400) / 320) + 1``. A one-off probe on 720 samples checks the
width and the frame count when the model's shapes are symbolic.

:class:`Recogniser` offers :meth:`~Recogniser.log_probs` (audio -> log-softmax ``[frames, V]``):

- normalisation ``(x - mean) / sqrt(var + 1e-7)`` uses the mean and (population) variance of
  the whole utterance, computed in blocks, also when the model runs in chunks;
- audio of any length runs in chunks of ``chunk_s`` seconds, each with up to ``context_s``
  seconds of neighbouring audio on both sides whose frames are computed and discarded; chunk
  inputs start on multiples of 320 samples so their frames line up exactly with an
  unchunked run (:func:`chunk_plan`), and memory stays bounded by the chunk size;
- fewer than 400 samples give zero frames; constant (silent) audio gives certain blank on
  every frame without running the model; other rates are resampled to 16 kHz first.

Raises :class:`~facts.toolkit.errors.FactsError` with one line naming the model or audio for
a missing or unloadable model, a wrong input/output name, rank or width, empty audio and
NaN or infinite samples.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.hashing import file_sha256
from facts.toolkit.progress import Progress

from .aligned import LOG_FLOOR
from .frame_align import HOP, RATE, WINDOW, n_recogniser_frames
from .inventory import Inventory, inventory_for_model

EPS = 1e-7
INPUT = "input_values"
OUTPUT = "logits"
PROVIDERS = ("auto", "cpu", "cuda")
_BLOCK = 1 << 20


@dataclass(frozen=True)
class Chunk:
    """One model run: input samples ``[start, stop)``; its output rows ``[keep_from, keep_to)``
    are frames ``[frame_from, frame_from + keep_to - keep_from)`` of the whole utterance."""

    start: int
    stop: int
    keep_from: int
    keep_to: int
    frame_from: int


def chunk_plan(n_samples: int, chunk_frames: int, context_frames: int) -> list[Chunk]:
    """How ``n_samples`` of audio are cut into model runs (see the module docstring)."""
    total = n_recogniser_frames(n_samples)
    chunk_frames = max(1, int(chunk_frames))
    context_frames = max(0, int(context_frames))
    plan = []
    for a in range(0, total, chunk_frames):
        b = min(a + chunk_frames, total)
        left = min(context_frames, a)
        right = min(context_frames, total - b)
        first, last = a - left, b + right - 1
        plan.append(Chunk(HOP * first, HOP * last + WINDOW, left, left + (b - a), a))
    return plan


def utterance_stats(x: np.ndarray) -> tuple[float, float]:
    """Mean and population variance of ``x``, accumulated in float64 blocks."""
    n = x.shape[0]
    total = 0.0
    for s in range(0, n, _BLOCK):
        total += float(np.sum(x[s : s + _BLOCK], dtype=np.float64))
    mean = total / n
    sq = 0.0
    for s in range(0, n, _BLOCK):
        d = x[s : s + _BLOCK].astype(np.float64) - mean
        sq += float(np.dot(d, d))
    return mean, sq / n


def check_samples(x: np.ndarray, source: str | os.PathLike[str] | None = None) -> np.ndarray:
    """``x`` as 1-D float32; refuse empty audio and NaN or infinite samples."""
    x = np.asarray(x)
    if x.ndim != 1:
        raise FormatError(source, f"the recogniser needs mono audio [samples], got shape {x.shape}")
    if x.shape[0] == 0:
        raise FormatError(source, "the audio is empty (0 samples)")
    x = x.astype(np.float32, copy=False)
    for s in range(0, x.shape[0], _BLOCK):
        bad = ~np.isfinite(x[s : s + _BLOCK])
        if bad.any():
            i = s + int(np.argmax(bad))
            kind = "NaN" if np.isnan(x[i]) else "infinite"
            raise FormatError(source, f"audio sample {i} ({i / RATE:.3f} s at 16 kHz) is {kind}")
    return x


def blank_log_probs(n_frames: int, width: int, blank: int) -> np.ndarray:
    """Log-probabilities that are certain blank on every frame (``LOG_FLOOR`` elsewhere)."""
    out = np.full((n_frames, width), LOG_FLOOR, dtype=np.float32)
    out[:, blank] = 0.0
    return out


def _log_softmax(z: np.ndarray) -> np.ndarray:
    z = z.astype(np.float64)
    m = z.max(axis=-1, keepdims=True)
    return (z - m - np.log(np.exp(z - m).sum(axis=-1, keepdims=True))).astype(np.float32)


def _providers(provider: str) -> list[str]:
    import onnxruntime as ort

    available = ort.get_available_providers()
    if provider not in PROVIDERS:
        raise FactsError(f"unknown execution provider {provider!r}; choose one of {', '.join(PROVIDERS)}")
    if provider == "cuda":
        if "CUDAExecutionProvider" not in available:
            raise FactsError("--provider cuda: onnxruntime has no CUDAExecutionProvider here (install onnxruntime-gpu)")
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    if provider == "auto" and "CUDAExecutionProvider" in available:
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    return ["CPUExecutionProvider"]


class Recogniser:
    """An ONNX phoneme recogniser with its vocabulary; see the module docstring."""

    def __init__(
        self,
        model: str | os.PathLike[str],
        inventory: Inventory | None = None,
        *,
        threads: int | None = None,
        provider: str = "auto",
        chunk_s: float = 20.0,
        context_s: float = 1.0,
    ) -> None:
        import onnxruntime as ort

        self.path = Path(model)
        if not self.path.is_file():
            raise FactsError(f"{self.path}: no such model file")
        if not chunk_s > 0 or not context_s >= 0:
            raise FactsError(f"chunk length must be > 0 and context >= 0 seconds, got {chunk_s} and {context_s}")
        self.inventory = inventory if inventory is not None else inventory_for_model(self.path)
        self.chunk_frames = max(1, int(round(chunk_s * 50)))
        self.context_frames = int(round(context_s * 50))
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = int(threads)
            opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(self.path), sess_options=opts, providers=_providers(provider))
        except FactsError:
            raise
        except Exception as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise FactsError(f"{self.path}: not a loadable ONNX model ({first})") from None
        self._check_interface()
        self._sha256: str | None = None

    @property
    def providers(self) -> list[str]:
        """The execution providers the session uses."""
        return list(self.session.get_providers())

    @property
    def sha256(self) -> str:
        """SHA-256 of the model file (computed once, for provenance)."""
        if self._sha256 is None:
            self._sha256 = file_sha256(self.path)
        return self._sha256

    def _check_interface(self) -> None:
        ins, outs = self.session.get_inputs(), self.session.get_outputs()
        names = [i.name for i in ins]
        if names != [INPUT]:
            raise FactsError(f"{self.path}: model inputs are {names}, "
                             f"the recogniser contract needs exactly ['{INPUT}']")
        if len(ins[0].shape) != 2 or ins[0].type != "tensor(float)":
            raise FactsError(f"{self.path}: input '{INPUT}' is {ins[0].type} of rank {len(ins[0].shape)}, "
                             "expected float32 [batch, samples]")
        out = next((o for o in outs if o.name == OUTPUT), None)
        if out is None:
            raise FactsError(f"{self.path}: model has no output '{OUTPUT}' (outputs: {[o.name for o in outs]})")
        if len(out.shape) != 3:
            raise FactsError(f"{self.path}: output '{OUTPUT}' has rank {len(out.shape)}, "
                             "expected [batch, frames, vocabulary]")
        probe = self._run(np.zeros((1, 720), np.float32))
        width = len(self.inventory)
        if probe.shape[2] != width:
            raise FactsError(
                f"{self.path}: model gives {probe.shape[2]} logits per frame but the vocabulary "
                f"({self.inventory.source or 'built in'}) has {width} tokens"
            )
        if probe.shape[1] != 2:
            raise FactsError(f"{self.path}: 720 samples gave {probe.shape[1]} frames, "
                             "not 2: not a 20 ms/25 ms wav2vec2 front end")

    def _run(self, x: np.ndarray) -> np.ndarray:
        try:
            return self.session.run([OUTPUT], {INPUT: x})[0]
        except Exception as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise FactsError(f"{self.path}: the model failed to run ({first})") from None

    def plan(self, n_samples: int) -> list[Chunk]:
        """The chunks :meth:`log_probs` runs for ``n_samples`` of 16 kHz audio."""
        return chunk_plan(n_samples, self.chunk_frames, self.context_frames)

    def log_probs(
        self,
        samples: np.ndarray,
        rate: int = RATE,
        *,
        source: str | os.PathLike[str] | None = None,
        show_progress: bool = False,
    ) -> np.ndarray:
        """Log-softmax float32 ``[frames, V]`` for mono ``samples`` at ``rate`` Hz."""
        x = check_samples(samples, source)
        if int(rate) != RATE:
            from facts.toolkit.resample import resample_audio

            x = resample_audio(x, int(rate), RATE, source=source)
        return self.log_probs_16k(x, show_progress=show_progress)

    def log_probs_16k(self, x: np.ndarray, *, show_progress: bool = False) -> np.ndarray:
        """:meth:`log_probs` for audio already checked and at 16 kHz."""
        width = len(self.inventory)
        n_frames = n_recogniser_frames(x.shape[0])
        if n_frames == 0:
            return np.zeros((0, width), dtype=np.float32)
        mean, var = utterance_stats(x)
        if var == 0.0:
            return blank_log_probs(n_frames, width, self.inventory.blank)
        scale = 1.0 / np.sqrt(var + EPS)
        out = np.empty((n_frames, width), dtype=np.float32)
        plan = self.plan(x.shape[0])
        bar = Progress(len(plan), "recognising", "chunk") if show_progress and len(plan) > 1 else None
        for c in plan:
            inp = ((x[c.start : c.stop].astype(np.float64) - mean) * scale).astype(np.float32)[None]
            logits = self._run(inp)
            expected = n_recogniser_frames(c.stop - c.start)
            if logits.shape != (1, expected, width):
                raise FactsError(f"{self.path}: {c.stop - c.start} samples gave logits {logits.shape}, "
                                 f"expected (1, {expected}, {width})")
            n = c.keep_to - c.keep_from
            out[c.frame_from : c.frame_from + n] = _log_softmax(logits[0, c.keep_from : c.keep_to])
            if bar is not None:
                bar.update()
        if bar is not None:
            bar.close()
        return out
