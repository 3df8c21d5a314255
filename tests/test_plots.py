"""Curve, training and confusion plots: valid PNGs of the asked size with something drawn."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from facts.phonemes.visemes import VISEMES
from facts.render.plots import plot_confusion, plot_curves, plot_training_curves, read_training_log
from facts.toolkit.clip import Clip
from facts.toolkit.errors import FactsError, FormatError, MissingDependencyError

pytest.importorskip("matplotlib")
Image = pytest.importorskip("PIL.Image")


def _check_png(path: Path, size: tuple[int, int]) -> np.ndarray:
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = Image.open(path)
    assert img.size == size
    pixels = np.asarray(img.convert("RGB"))
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 20  # not blank
    return pixels


def _clips() -> dict[str, Clip]:
    t = np.arange(90) / 30.0
    src = Clip(np.stack([np.sin(t * 3) ** 2, np.cos(t) ** 2], axis=1), ("jawOpen", "mouthClose"), 30)
    out = Clip(np.stack([0.5 * np.sin(t * 3) ** 2, np.zeros_like(t)], axis=1), ("JawOpen", "MouthClose"), 30)
    return {"source": src, "transferred": out}


def test_plot_curves_with_viseme_timeline(tmp_path: Path) -> None:
    ids = np.repeat(np.array([0, 1, 12, 1, 0, 7]), 15)
    path = plot_curves(tmp_path / "c.png", _clips(), ["jawOpen", "mouthClose"], viseme_ids=ids, size=(800, 400))
    with_visemes = _check_png(path, (800, 400))
    plain = _check_png(
        plot_curves(tmp_path / "p.png", _clips(), ["jawOpen", "mouthClose"], size=(800, 400)), (800, 400)
    )
    assert (with_visemes != plain).any(axis=-1).mean() > 0.05  # the shading is visible


def test_plot_curves_default_size_grows_with_controls(tmp_path: Path) -> None:
    _check_png(plot_curves(tmp_path / "c.png", _clips(), ["JAWOPEN"]), (1000, 240))


def test_plot_curves_unknown_control_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(FactsError, match="no clip has a control 'cheekPuff'"):
        plot_curves(tmp_path / "c.png", _clips(), ["cheekPuff"])
    with pytest.raises(ValueError):
        plot_curves(tmp_path / "c.png", _clips(), ["jawOpen"], viseme_ids=np.array([0, len(VISEMES)]))
    assert not (tmp_path / "c.png").exists()


def _metrics(path: Path) -> Path:
    lines = [json.dumps({"schema": "facts.metrics", "version": 1})]
    lines += [json.dumps({"step": s, "loss": 1.0 / (s + 1), "acc": s / 40}) for s in range(0, 400, 10)]
    lines.insert(5, json.dumps({"step": 35, "lr": 1e-4}))
    path.write_text("\n".join(lines) + "\n\n")
    return path


def test_training_curves(tmp_path: Path) -> None:
    log = _metrics(tmp_path / "metrics.jsonl")
    assert len(read_training_log(log)) == 41
    _check_png(plot_training_curves(tmp_path / "t.png", log, ["loss", "acc"], size=(600, 500)), (600, 500))


def test_training_curves_errors(tmp_path: Path) -> None:
    log = _metrics(tmp_path / "metrics.jsonl")
    with pytest.raises(FactsError, match="no line has 'val_loss'; keys there: acc, loss, lr"):
        plot_training_curves(tmp_path / "t.png", log, ["val_loss"])
    log.write_text('{"step": 1, "loss": 2}\n{"step": 2, "loss"\n')
    with pytest.raises(FormatError, match="line 2"):
        plot_training_curves(tmp_path / "t.png", log, ["loss"])
    with pytest.raises(FactsError, match="cannot read"):
        read_training_log(tmp_path / "missing.jsonl")


def test_confusion(tmp_path: Path) -> None:
    m = np.random.default_rng(4).random((16, 16))
    _check_png(plot_confusion(tmp_path / "m.png", m, VISEMES, VISEMES, "viseme confusion"), (700, 620))
    with pytest.raises(ValueError):
        plot_confusion(tmp_path / "m.png", m[:3], VISEMES, VISEMES, "")


def test_without_matplotlib_says_what_to_install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(MissingDependencyError, match=r"facts\[plots\]"):
        plot_confusion(tmp_path / "m.png", np.eye(2), ["a", "b"], ["a", "b"], "")
