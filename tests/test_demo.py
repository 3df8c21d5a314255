"""facts demo --quick: every stage of the pipeline runs through the CLI and leaves its outputs."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from facts.cli import main
from facts.evaluation.report import read_metrics


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("demo") / "out"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = main(["demo", "--quick", "-o", str(out)])
    assert status == 0, buf.getvalue()[-2000:]
    return out, buf.getvalue()


def test_every_output_exists(demo: tuple[Path, str]) -> None:
    out, printed = demo
    expected = [
        "real/S07-001-60fps.npz", "real/S07-001-60fps.csv", "corpus/manifest.csv", "corpus/corpus.json",
        "dataset/meta.json", "runs/viseme/best.safetensors", "runs/style/best.safetensors",
        "runs/stargan/final.safetensors", "runs/stargan/metrics.jsonl", "exports/stargan.v1.onnx",
        "exports/stargan.v1.json", "transferred/S07-001-happy.csv", "report/metrics.json", "report/report.md",
        "report/curves.png", "report/preview.gif", "report/preview.png", "report/training.png", "demo.json",
    ]
    missing = [p for p in expected if not (out / p).is_file()]
    assert not missing
    assert len(list((out / "transferred").glob("s0*-*.csv"))) == 1  # the held-out synthetic take
    assert all((out / p).stat().st_size > 0 for p in expected)
    shown_paths = ("exports/stargan.v1.onnx", "report/metrics.json", "transferred/S07-001-happy.csv",
                   "corpus/manifest.csv")
    for shown in shown_paths:
        assert str(out / shown) in printed  # the demo says where every output is


def test_metrics_parse_and_hold_the_headline_figures(demo: tuple[Path, str]) -> None:
    out, printed = demo
    m = read_metrics(out / "report" / "metrics.json")
    assert m["model"].endswith("stargan.v1.onnx") and m["backend"] == "onnx"
    tr = m["transferred"]
    for key in ("style_acc", "viseme_agreement", "viseme_audio_agreement", "bilabial_closure", "cycle_error", "jitter"):
        assert tr[key] is not None and 0.0 <= tr[key] <= 1.0, key
    assert m["paired"]["pairs"] == m["transfers"] > 0
    assert "headline metrics" in printed and str(out / "report" / "report.md") in printed
    summary = json.loads((out / "demo.json").read_text())
    assert summary["schema"] == "facts.demo" and summary["quick"] is True
    stages = [s["stage"] for s in summary["stages"]]
    for stage in ("synth", "align", "build-dataset", "train viseme", "train style-classifier", "train stargan",
                  "export-onnx", "transfer", "evaluate", "convert", "info"):
        assert stage in stages


def test_a_foreign_folder_is_not_replaced_without_force(tmp_path: Path) -> None:
    keep = tmp_path / "mine" / "notes.txt"
    keep.parent.mkdir()
    keep.write_text("precious")
    assert main(["demo", "--quick", "-o", str(keep.parent)]) == 1
    assert keep.read_text() == "precious"


def test_demo_ends_by_pointing_at_the_html_report(demo: tuple[Path, str]) -> None:
    out, printed = demo
    assert (out / "report" / "report.html").is_file()
    assert printed.rstrip().splitlines()[-1] == f"open {out / 'report' / 'report.html'}"
