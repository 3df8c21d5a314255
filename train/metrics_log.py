"""Metric logging for a run: JSON Lines always, TensorBoard when it is installed.

:class:`MetricsLog` appends one JSON object per call to ``metrics.jsonl`` in the run directory
(``{"step": ..., "phase": "train"|"val", "time": ..., <metric>: <number>}``) and mirrors the
numbers to ``tensorboard/`` when ``torch.utils.tensorboard`` imports (the optional
``tensorboard`` package). Only the main process logs; other ranks get a log that drops
everything. A row that cannot be appended (a full disk, a folder made read-only) stops
training with one :class:`~facts.toolkit.errors.FactsError` naming the file.
:func:`truncate_metrics` drops rows past a resumed step (a damaged row is a
:class:`~facts.toolkit.errors.FormatError` naming its line);
:func:`facts.render.plots.read_training_log` reads a file back.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from facts.toolkit.atomic import atomic_file, os_error_reason
from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.json_input import loads


class MetricsLog:
    """Append-only metrics for one run directory (``enabled=False``: a no-op log)."""

    def __init__(self, run_dir: Path, enabled: bool = True, tensorboard: bool = True) -> None:
        self.enabled = enabled
        self.path = run_dir / "metrics.jsonl"
        self._tb: Any = None
        if enabled and tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # tensorboard is optional
                SummaryWriter = None
            if SummaryWriter is not None:
                self._tb = SummaryWriter(str(run_dir / "tensorboard"))

    def write(self, step: int, phase: str, metrics: dict[str, float]) -> None:
        """Record ``metrics`` for ``step``; non-finite numbers are written as null."""
        if not self.enabled:
            return
        row: dict[str, Any] = {"step": int(step), "phase": phase, "time": round(time.time(), 3)}
        for k, v in metrics.items():
            v = float(v)
            row[k] = v if math.isfinite(v) else None
            if self._tb is not None and math.isfinite(v):
                self._tb.add_scalar(f"{phase}/{k}", v, step)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "a", encoding="utf-8") as f:
                f.write(json.dumps(row) + "\n")
        except OSError as e:
            raise FactsError(f"{self.path}: cannot append the step {step} metrics ({os_error_reason(e)}); "
                             "training stopped") from None

    def close(self) -> None:
        """Flush TensorBoard."""
        if self._tb is not None:
            self._tb.close()
            self._tb = None


def truncate_metrics(path: Path, step: int) -> None:
    """Drop the rows after ``step`` (a resumed run logs them again); atomic, no-op if absent."""
    if not path.is_file():
        return
    keep = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(keepends=True), start=1):
        if not line.strip():
            continue
        row = loads(line, path, "the metrics row", line=n)
        if not isinstance(row, dict) or not isinstance(row.get("step"), int):
            raise FormatError(path, "a metrics row without a whole-number 'step'", line=n)
        if row["step"] <= step:
            keep.append(line)
    with atomic_file(path) as tmp:
        tmp.write_text("".join(keep), encoding="utf-8")
