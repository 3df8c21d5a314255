"""The aligned-take file (``.npz``): per-animation-frame phoneme and viseme probabilities.

Every phone source (the ONNX recogniser, a TextGrid, the built-in aligner) writes this same
file, so later stages do not care where phones came from. Contents, schema
``facts.aligned`` version 1:

- ``phoneme_logprobs`` float32 ``[frames, V]``: log-probabilities over the token inventory
  (V = 392 for the default vocabulary), finite: zero probability is stored as ``LOG_FLOOR``;
- ``viseme_probs`` float32 ``[frames, 16]``: rows sum to 1, classes in
  :data:`facts.phonemes.visemes.VISEMES` order;
- ``frame_times`` float64 ``[frames]``: the animation frame times (seconds) they belong to;
- ``fps``, ``tokens`` (the inventory by index), ``visemes``, ``phone_source`` and
  ``provenance`` (JSON: hashes of model, vocabulary and inputs, and the options used).

:func:`read_aligned` refuses other schema versions (:class:`SchemaVersionError`) and
malformed contents (:class:`FormatError`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from facts.toolkit.errors import FormatError
from facts.toolkit.json_input import Obj, loads
from facts.toolkit.versioned_npz import open_versioned_npz, require, schema_of, write_versioned_npz

from .visemes import N_VISEMES, VISEMES

SCHEMA = "facts.aligned"
VERSION = 1
KNOWN_VERSIONS = (1,)
LOG_FLOOR = -50.0


@dataclass(frozen=True, eq=False)
class AlignedTake:
    """Phoneme log-probabilities and viseme probabilities for each animation frame."""

    phoneme_logprobs: np.ndarray
    viseme_probs: np.ndarray
    frame_times: np.ndarray
    fps: float
    tokens: tuple[str, ...]
    phone_source: str
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "phoneme_logprobs", np.ascontiguousarray(self.phoneme_logprobs, np.float32))
        object.__setattr__(self, "viseme_probs", np.ascontiguousarray(self.viseme_probs, np.float32))
        object.__setattr__(self, "frame_times", np.ascontiguousarray(self.frame_times, np.float64))
        object.__setattr__(self, "tokens", tuple(self.tokens))
        _check(self, None)

    @property
    def n_frames(self) -> int:
        """Number of animation frames covered."""
        return int(self.viseme_probs.shape[0])

    def viseme_ids(self) -> np.ndarray:
        """The most probable viseme per frame (int64 ``[frames]``)."""
        return self.viseme_probs.argmax(axis=1)


def _check(t: AlignedTake, path: str | os.PathLike[str] | None) -> None:
    f = t.viseme_probs.shape[0] if t.viseme_probs.ndim == 2 else -1
    if t.viseme_probs.ndim != 2 or t.viseme_probs.shape[1] != N_VISEMES:
        raise FormatError(path, f"viseme_probs must be [frames, {N_VISEMES}], got {t.viseme_probs.shape}")
    if t.phoneme_logprobs.shape != (f, len(t.tokens)):
        raise FormatError(path, f"phoneme_logprobs must be [{f}, {len(t.tokens)}], got {t.phoneme_logprobs.shape}")
    if t.frame_times.shape != (f,):
        raise FormatError(path, f"frame_times must be [{f}], got {t.frame_times.shape}")
    if f == 0:
        raise FormatError(path, "the aligned take has zero frames")
    for name, a in (("phoneme_logprobs", t.phoneme_logprobs), ("viseme_probs", t.viseme_probs)):
        bad = ~np.isfinite(a)
        if bad.any():
            frame, col = (int(v) for v in np.argwhere(bad)[0])
            raise FormatError(path, f"{name} is not finite", frame=frame, column=col)
    sums = t.viseme_probs.sum(axis=1)
    off = np.abs(sums - 1.0) > 1e-3
    if off.any():
        frame = int(np.argmax(off))
        raise FormatError(path, f"viseme_probs row sums to {sums[frame]:.4f}, not 1", frame=frame)


def write_aligned(path: str | os.PathLike[str], take: AlignedTake) -> Path:
    """Write ``take`` to ``path`` atomically (temporary file, then rename); return the path."""
    return write_versioned_npz(
        path,
        SCHEMA,
        VERSION,
        {
            "phoneme_logprobs": take.phoneme_logprobs,
            "viseme_probs": take.viseme_probs,
            "frame_times": take.frame_times,
            "fps": np.array(take.fps),
            "tokens": np.array(take.tokens, dtype=np.str_),
            "visemes": np.array(VISEMES, dtype=np.str_),
            "phone_source": np.array(take.phone_source),
            "provenance": np.array(json.dumps(take.provenance, sort_keys=True)),
        },
    )


def is_aligned_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is an ``.npz`` that declares the aligned-take schema."""
    return schema_of(path) == SCHEMA


def read_aligned(path: str | os.PathLike[str]) -> AlignedTake:
    """Read an aligned take; refuse unknown schema versions and malformed contents."""
    with open_versioned_npz(path, SCHEMA, KNOWN_VERSIONS, "facts aligned") as z:
        require(z, path, ("phoneme_logprobs", "viseme_probs", "frame_times", "fps", "tokens", "visemes",
                          "phone_source", "provenance"), SCHEMA)
        visemes = tuple(str(v) for v in z["visemes"])
        if visemes != VISEMES:
            raise FormatError(path, f"viseme set {visemes} differs from this build's {VISEMES}")
        try:
            take = AlignedTake(
                phoneme_logprobs=z["phoneme_logprobs"],
                viseme_probs=z["viseme_probs"],
                frame_times=z["frame_times"],
                fps=float(z["fps"]),
                tokens=tuple(str(t) for t in z["tokens"]),
                phone_source=str(z["phone_source"]),
                provenance=loads(str(z["provenance"]), path, "the provenance member", Obj()),
            )
        except FormatError as e:
            raise FormatError(path, e.reason, frame=e.frame, column=e.column) from None
    return take


def describe(take: AlignedTake) -> list[str]:
    """Lines for ``facts info``: frames, rate, source and the viseme histogram."""
    ids = take.viseme_ids()
    counts = np.bincount(ids, minlength=N_VISEMES)
    hist = " ".join(f"{v}:{c}" for v, c in zip(VISEMES, counts) if c)
    return [
        "format: facts aligned take (schema facts.aligned v%d)" % VERSION,
        f"frames: {take.n_frames}  fps: {take.fps:g}  duration: {take.n_frames / take.fps:.3f} s",
        f"phone source: {take.phone_source}  inventory: {len(take.tokens)} tokens",
        f"visemes (argmax frames): {hist}",
    ]
