"""Curve, training and confusion plots as PNG files (matplotlib, Agg backend, no display).

- :func:`plot_curves`: chosen controls of several clips (source, transferred ...) over time, one
  panel per control, with the viseme timeline shaded behind.
- :func:`plot_training_curves`: metrics from the trainer's JSONL log against ``step``.
- :func:`plot_confusion`: a matrix (viseme confusion, say) as a labelled heat map.

matplotlib is the optional extra ``plots``; without it these raise
:class:`~facts.toolkit.errors.MissingDependencyError`. Bad input a user can cause (a control
no clip has, a metrics line that is not JSON, a key no line has) raises
:class:`~facts.toolkit.errors.FactsError` / :class:`~facts.toolkit.errors.FormatError`. Every
plot is written atomically; ``size`` is the image size in pixels (at 100 dpi).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from facts.phonemes.visemes import VISEMES
from facts.toolkit.atomic import atomic_file
from facts.toolkit.clip import Clip
from facts.toolkit.errors import FactsError, MissingDependencyError
from facts.toolkit.json_input import loads

_DPI = 100


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError as e:
        raise MissingDependencyError("matplotlib", "plotting", extra="plots") from e
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | PathLike[str]) -> Path:
    plt = _pyplot()
    try:
        with atomic_file(path) as tmp:
            fig.savefig(tmp, format="png", dpi=_DPI)
    finally:
        plt.close(fig)
    return Path(path)


def _figure(size: tuple[int, int], rows: int = 1) -> tuple[Any, Any]:
    plt = _pyplot()
    fig, axes = plt.subplots(rows, 1, figsize=(size[0] / _DPI, size[1] / _DPI), dpi=_DPI, squeeze=False, sharex=True)
    return fig, axes[:, 0]


def _segments(ids: np.ndarray) -> list[tuple[int, int, int]]:
    """Runs of equal values: (start, end exclusive, value)."""
    cuts = np.flatnonzero(np.diff(ids)) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [len(ids)]])
    return [(int(s), int(e), int(ids[s])) for s, e in zip(starts, ends)]


def _column(clip: Clip, control: str) -> np.ndarray | None:
    key = control.casefold()
    for i, name in enumerate(clip.names):
        if name.casefold() == key:
            return clip.values[:, i]
    return None


def plot_curves(
    path: str | PathLike[str],
    clips: Mapping[str, Clip],
    controls: Sequence[str],
    viseme_ids: np.ndarray | None = None,
    fps: float | None = None,
    size: tuple[int, int] | None = None,
) -> Path:
    """Plot ``controls`` (matched case-insensitively) of each labelled clip against time.

    ``viseme_ids`` [frames] (indices into :data:`~facts.phonemes.visemes.VISEMES`, at ``fps``,
    default the first clip's) shades each non-silent viseme span and names it. ``size``
    defaults to 1000 px wide and 180 px per control (plus 60).
    """
    if not clips:
        raise ValueError("no clips to plot")
    if not controls:
        raise ValueError("no controls to plot")
    for control in controls:
        if all(_column(c, control) is None for c in clips.values()):
            some = next(iter(clips.values()))
            raise FactsError(
                f"no clip has a control {control!r}; "
                f"controls of {next(iter(clips))!r} include: {', '.join(some.names[:12])}"
            )
    size = size or (1000, 60 + 180 * len(controls))
    fig, axes = _figure(size, len(controls))
    if viseme_ids is not None:
        ids = np.asarray(viseme_ids, dtype=np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= len(VISEMES)):
            raise ValueError(f"viseme ids must be 0..{len(VISEMES) - 1}")
        rate = fps or next(iter(clips.values())).fps
        colours = _pyplot().get_cmap("tab20")
        for ax in axes:
            for start, end, v in _segments(ids):
                if v == 0:
                    continue
                ax.axvspan(start / rate, end / rate, color=colours(v % 20), alpha=0.25, lw=0)
        for start, end, v in _segments(ids):
            if v:
                axes[0].text(
                    (start + end) / 2 / rate,
                    1.02,
                    VISEMES[v],
                    transform=axes[0].get_xaxis_transform(),
                    ha="center",
                    va="bottom",
                    fontsize=7,
                )
    for ax, control in zip(axes, controls):
        for label, clip in clips.items():
            col = _column(clip, control)
            if col is not None:
                ax.plot(clip.frame_times(), col, label=label, lw=1.2)
        ax.set_ylabel(control, fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    return _save(fig, path)


def read_training_log(path: str | PathLike[str]) -> list[dict[str, Any]]:
    """The JSON objects of a JSONL metrics log that carry a ``step`` (others, e.g. a header, skipped)."""
    rows = []
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except OSError as e:
        raise FactsError(f"{path}: cannot read metrics log ({e.strerror or e})") from e
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        row = loads(line, path, "the metrics row", line=n)
        if isinstance(row, dict) and "step" in row:
            rows.append(row)
    return rows


def plot_training_curves(
    path: str | PathLike[str],
    metrics_jsonl_path: str | PathLike[str],
    keys: Sequence[str],
    size: tuple[int, int] | None = None,
) -> Path:
    """Plot each of ``keys`` against ``step`` from the trainer's JSONL log, one panel per key."""
    rows = read_training_log(metrics_jsonl_path)
    if not keys:
        raise ValueError("no keys to plot")
    present = sorted({k for r in rows for k in r if k != "step"})
    for key in keys:
        if not any(key in r for r in rows):
            raise FactsError(f"{metrics_jsonl_path}: no line has {key!r}; keys there: {', '.join(present) or '(none)'}")
    size = size or (900, 60 + 200 * len(keys))
    fig, axes = _figure(size, len(keys))
    for ax, key in zip(axes, keys):
        pts = [(float(r["step"]), float(r[key])) for r in rows if isinstance(r.get(key), (int, float))]
        steps, values = zip(*pts) if pts else ((), ())
        ax.plot(steps, values, lw=1.2)
        ax.set_ylabel(key, fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("step")
    fig.tight_layout()
    return _save(fig, path)


def plot_confusion(
    path: str | PathLike[str],
    matrix: np.ndarray,
    row_labels: Sequence[str],
    col_labels: Sequence[str],
    title: str = "",
    size: tuple[int, int] = (700, 620),
) -> Path:
    """A heat map of ``matrix`` [rows, cols] with labelled axes; cells annotated when it is small."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.ndim != 2 or m.shape != (len(row_labels), len(col_labels)):
        raise ValueError(f"matrix {m.shape} does not match {len(row_labels)} row and {len(col_labels)} column labels")
    fig, (ax,) = _figure(size)
    im = ax.imshow(m, cmap="viridis", aspect="auto", interpolation="nearest")
    fig.colorbar(im, ax=ax)
    ax.set_xticks(range(len(col_labels)), labels=list(col_labels), fontsize=7, rotation=90)
    ax.set_yticks(range(len(row_labels)), labels=list(row_labels), fontsize=7)
    if m.size <= 400:
        top = np.nanmax(m) if m.size else 0.0
        for (i, j), v in np.ndenumerate(m):
            ax.text(j, i, f"{v:.2g}", ha="center", va="center", fontsize=6, color="white" if v < 0.6 * top else "black")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)
