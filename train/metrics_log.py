"""Metric logging for a run: JSON Lines always, TensorBoard when it is installed.

:class:`MetricsLog` appends one JSON object per call to ``metrics.jsonl`` in the run directory
(``{"step": ..., "phase": "train"|"val", "time": ..., <metric>: <number>}``) and mirrors the
numbers to ``tensorboard/`` when ``torch.utils.tensorboard`` imports (the optional
``tensorboard`` package). Only the main process logs; other ranks get a log that drops
everything. :func:`truncate_metrics` drops rows past a resumed step;
:func:`facts.render.plots.read_training_log` reads a file back.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from facts.toolkit.atomic import atomic_file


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
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(row) + "\n")

    def close(self) -> None:
        """Flush TensorBoard."""
        if self._tb is not None:
            self._tb.close()
            self._tb = None


def truncate_metrics(path: Path, step: int) -> None:
    """Drop the rows after ``step`` (a resumed run logs them again); atomic, no-op if absent."""
    if not path.is_file():
        return
    keep = [line for line in path.read_text(encoding="utf-8").splitlines(keepends=True)
            if line.strip() and json.loads(line)["step"] <= step]
    with atomic_file(path) as tmp:
        tmp.write_text("".join(keep), encoding="utf-8")
