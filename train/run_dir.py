"""The layout of a training run directory and the resume-state files in it.

::

    RUN/config.toml                      the merged configuration (rewritten at each start)
    RUN/metrics.jsonl                    training and validation metrics
    RUN/checkpoints/step-00001000.safetensors   weights + header (facts.train.checkpoint)
    RUN/checkpoints/step-00001000.state.pt      optimisers, RNG and data-order state
    RUN/best.safetensors                 the best checkpoint by the validation metric
    RUN/final.safetensors                the checkpoint at the end of training

A step's pair of files is complete when both exist (each is written atomically, the state
first), so :meth:`RunDir.latest` never picks a half-written step. State files hold only
tensors and plain numbers and are read with ``torch.load(weights_only=True)``: a state file
holding any other Python object (a pickle facts did not write) is refused, never unpickled.
Raises :class:`~facts.toolkit.errors.FactsError` when there is nothing to resume.
"""

from __future__ import annotations

import io
import pickle
import re
import shutil
import warnings
from pathlib import Path
from typing import Any

import torch

from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FactsError, SchemaVersionError, first_sentence
from facts.toolkit.input_files import read_head

STATE_SCHEMA = "facts.train_state"
STATE_VERSION = 1
_STEP_RE = re.compile(r"^step-(\d+)\.safetensors$")
_ZIP_MAGIC = b"PK\x03\x04"  # torch.save's archive format


class RunDir:
    """Paths inside one run directory."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.checkpoints = self.path / "checkpoints"
        self.config = self.path / "config.toml"
        self.best = self.path / "best.safetensors"
        self.final = self.path / "final.safetensors"

    def ckpt_path(self, step: int) -> Path:
        """Weights file for ``step``."""
        return self.checkpoints / f"step-{step:08d}.safetensors"

    @staticmethod
    def state_path_for(ckpt: Path) -> Path:
        """The resume-state file that belongs to checkpoint ``ckpt``."""
        return ckpt.with_name(ckpt.name.removesuffix(".safetensors") + ".state.pt")

    def steps(self) -> list[int]:
        """Steps with a complete checkpoint pair, ascending."""
        if not self.checkpoints.is_dir():
            return []
        found = []
        for p in self.checkpoints.iterdir():
            m = _STEP_RE.match(p.name)
            if m and self.state_path_for(p).is_file():
                found.append(int(m.group(1)))
        return sorted(found)

    def latest(self) -> Path | None:
        """The newest complete checkpoint, or ``None``."""
        steps = self.steps()
        return self.ckpt_path(steps[-1]) if steps else None

    def resume_target(self, explicit: str | Path | None) -> Path:
        """The checkpoint to resume from: ``explicit``, else the latest in this run."""
        if explicit:
            p = Path(explicit)
            if not p.is_file():
                raise FactsError(f"{p}: no such checkpoint to resume from")
            if not self.state_path_for(p).is_file():
                raise FactsError(f"{p}: no resume state beside it ({self.state_path_for(p).name}); "
                                 "only step checkpoints in a run's checkpoints/ folder can be resumed")
            return p
        latest = self.latest()
        if latest is None:
            raise FactsError(f"{self.path}: no checkpoint to resume from (start without --resume)")
        return latest

    def prune(self, keep_last: int) -> None:
        """Delete all but the newest ``keep_last`` step checkpoints (``best``/``final`` stay)."""
        steps = self.steps()
        for step in steps[: max(0, len(steps) - max(keep_last, 1))]:
            ckpt = self.ckpt_path(step)
            ckpt.unlink(missing_ok=True)
            self.state_path_for(ckpt).unlink(missing_ok=True)

    def copy_to(self, ckpt: Path, dest: Path) -> None:
        """Copy a checkpoint to ``dest`` atomically (used for ``best`` and ``final``)."""
        with atomic_file(dest) as tmp:
            shutil.copyfile(ckpt, tmp)


def save_state(path: Path, state: dict[str, Any]) -> None:
    """Write a resume-state dict (tensors and plain numbers only) atomically."""
    buf = io.BytesIO()
    torch.save({"schema": STATE_SCHEMA, "version": STATE_VERSION, **state}, buf)
    with atomic_file(path) as tmp:
        # Written by Python, so a full disk is an OSError that atomic_file reports on one line.
        tmp.write_bytes(buf.getvalue())


def load_state(path: Path) -> dict[str, Any]:
    """Read a resume-state file (no code is unpickled) and check its version."""
    if read_head(path, 4, "resume-state file") != _ZIP_MAGIC:
        raise FactsError(f"{path}: not a facts resume-state file (not the zip archive torch.save writes; a bare "
                         "pickle is never loaded)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch's notes on foreign pickle protocols: the refusal says it
            state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        # torch's weights-only loader refused a Python object (its message, six lines, suggests
        # weights_only=False, which would run whatever the file holds).
        raise FactsError(f"{path}: not a facts resume-state file: it holds Python objects, not only tensors "
                         "and numbers (facts never loads those; resume from a checkpoint facts wrote)") from None
    except Exception as e:  # torch raises several error types for damaged or foreign files
        raise FactsError(f"{path}: cannot read resume state, a damaged file ({first_sentence(e)})") from None
    if not isinstance(state, dict) or state.get("schema") != STATE_SCHEMA:
        raise FactsError(f"{path}: not a facts resume-state file")
    if state.get("version") != STATE_VERSION:
        raise SchemaVersionError(path, STATE_SCHEMA, state.get("version"), (STATE_VERSION,))
    return state
