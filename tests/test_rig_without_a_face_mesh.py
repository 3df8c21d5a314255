"""Takes of a rig the bundled face mesh cannot drive (a custom headset rig at 25 Hz): the real-takes
recipe trains without keeping closures and says so, and ``facts evaluate`` measures everything but
the lips' gap, saying why; a closure loss, which cannot do without the gap, is refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from facts.cli import main

RECIPE = Path(__file__).resolve().parent.parent / "recipes" / "real-takes.toml"
NAMES = ("jaw_open", "lip_corner_puller_l", "lip_corner_puller_r", "brow_raiser", "eyes_closed_l", "eyes_closed_r")


def _write_take(path: Path, values: np.ndarray, fps: float) -> None:
    lines = ["time," + ",".join(NAMES)]
    lines += [f"{i / fps:.4f}," + ",".join(f"{v:.5f}" for v in row) for i, row in enumerate(values)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


@pytest.fixture(scope="module")
def takes(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("headset")
    rng = np.random.default_rng(0)
    rows = ["take,animation,emotion"]
    for k, emotion in enumerate(("neutral", "happy") * 3):
        t = np.arange(250) / 25.0
        x = 0.1 + 0.05 * np.sin(2 * np.pi * (0.3 + 0.1 * k) * t)[:, None] + rng.normal(0, 0.01, (250, len(NAMES)))
        if emotion == "happy":
            x[:, 1:3] += 0.4
        _write_take(d / f"t{k}.csv", np.clip(x, 0, 1), 25.0)
        rows.append(f"t{k},t{k}.csv,{emotion}")
    (d / "manifest.csv").write_text("\n".join(rows[:5]) + "\n", encoding="utf-8")
    (d / "held.csv").write_text("\n".join([rows[0], *rows[5:]]) + "\n", encoding="utf-8")
    assert main(["build-dataset", str(d / "manifest.csv"), "-o", str(d / "ds"), "--styles", "emotion",
                 "--val", "0"]) == 0
    return d


def test_the_recipe_trains_without_keeping_closures_and_evaluate_says_why(takes, tmp_path, capsys):
    run = tmp_path / "g"
    assert main(["train", "stargan", "--data", str(takes / "ds"), "--run", str(run), "--config", str(RECIPE),
                 "steps=2", "ckpt.every=2", "threads=1"]) == 0
    out = capsys.readouterr().out
    assert "closures: not kept (the face mesh" in out and "drives none of these 6 controls" in out
    assert "keep_closures = false" in (run / "config.toml").read_text()
    assert main(["export-onnx", str(run / "final.safetensors"), "-o", str(tmp_path / "g.onnx")]) == 0
    report = tmp_path / "report"
    assert main(["evaluate", str(tmp_path / "g.v1.onnx"), str(takes / "ds"), "--takes", str(takes / "held.csv"),
                 "--no-pictures", "-o", str(report)]) == 0
    metrics = json.loads((report / "metrics.json").read_text())
    assert metrics["lip_gap"] is None and metrics["transfers"] == 2
    assert metrics["transferred"]["closures_kept"] is None
    assert metrics["transferred"]["mouth_correlation"] is not None  # the rest is measured
    assert metrics["transferred"]["jaw_correlation"] is not None
    assert "lip closures not measured" in (report / "report.md").read_text()


def test_a_closure_loss_needs_the_lips_gap(takes, tmp_path, capsys):
    assert main(["train", "stargan", "--data", str(takes / "ds"), "--run", str(tmp_path / "c"),
                 "loss.lambda_closure=1", "loss.mouth=none", "steps=1"]) == 1
    err = capsys.readouterr().err
    assert "loss.lambda_closure needs the lips' gap, and the face mesh" in err and err.count("\n") == 1


def test_a_held_out_take_that_is_not_there_is_named_by_its_manifest_line(takes, tmp_path, capsys):
    run = tmp_path / "g"
    assert main(["train", "stargan", "--data", str(takes / "ds"), "--run", str(run), "--config", str(RECIPE),
                 "steps=1", "ckpt.every=1", "threads=1"]) == 0
    held = tmp_path / "held.csv"  # beside no takes: its rows' paths resolve from its own folder
    held.write_text((takes / "held.csv").read_text(), encoding="utf-8")
    capsys.readouterr()
    assert main(["evaluate", str(run / "final.safetensors"), str(takes / "ds"), "--takes", str(held),
                 "--no-pictures", "-o", str(tmp_path / "report")]) == 1
    err = capsys.readouterr().err
    assert f"{held}: line 2, take 't4': {tmp_path / 't4.csv'}: no such file" in err and err.count("\n") == 1
    assert not (tmp_path / "report").exists()
