"""facts fit-statistics, facts transfer --method and facts info on a statistics file, end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facts.cli import main
from facts.devkit.stores import emotion_takes
from facts.evaluation.metrics import lip_gap_model
from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
from facts.statistics.closure import CLOSED_GAP
from facts.toolkit.arkit import ARKIT_52
from facts.toolkit.formats import read_clip


def _take(rng: np.random.Generator, emotion: str, frames: int = 360) -> np.ndarray:
    """ARKit: 'flat' rests with a quiet face and a jaw that opens and shuts, 'wide' opens the mouth wide."""
    x = np.zeros((frames, len(ARKIT_52)), np.float32)
    col = {n: i for i, n in enumerate(ARKIT_52)}
    t = np.arange(frames) / 60.0
    jaw = 0.2 * (np.sin(2 * np.pi * 1.5 * t + rng.uniform(0, 6)) > 0)
    x[:, col["jawOpen"]] = jaw + (0.3 if emotion == "wide" else 0.0)
    x[:, col["browInnerUp"]] = (0.6 if emotion == "wide" else 0.1) + 0.05 * np.sin(2 * np.pi * 2 * t)
    return np.clip(x + rng.normal(0, 0.002, x.shape), 0, 1).astype(np.float32)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("stats-cli")
    rng = np.random.default_rng(3)
    takes = [(f"{e}{k}", e, _take(rng, e)) for k, e in enumerate(("flat", "wide") * 2)]
    assert main(["build-dataset", str(emotion_takes(d, takes)), "-o", str(d / "ds"), "--styles", "emotion"]) == 0
    assert main(["fit-statistics", str(d / "ds"), "-o", str(d / "stats.json")]) == 0
    return d


def test_fit_statistics_writes_a_versioned_file_with_the_lip_gap(data, capsys) -> None:
    doc = json.loads((data / "stats.json").read_text())
    assert doc["schema"] == "facts.style-statistics" and doc["version"] == 1
    assert doc["lip_gap"] is not None and len(doc["styles"]) == 2
    assert main(["info", str(data / "stats.json")]) == 0
    out = capsys.readouterr().out
    assert "facts statistics" in out and "emotion=wide" in out and "closures: kept" in out


def test_transfer_by_each_method_keeps_the_format_and_the_closures(data, tmp_path) -> None:
    src = data / "flat0.csv"
    gap = lip_gap_model(BlendshapeMesh.load(default_mesh_dir()), ARKIT_52)
    a = read_clip(src)
    cols = [a.names.index(n) for n in ("JawOpen", "BrowInnerUp")]
    x = a.values[:, [a.names.index(n[0].upper() + n[1:]) for n in ARKIT_52]]
    shut = gap.gap(x) < CLOSED_GAP
    assert shut.sum() > 30
    for method in ("offset", "moments", "spectral"):
        out = tmp_path / f"{method}.csv"
        assert main(["transfer", str(src), "--method", method, "--statistics", str(data / "stats.json"),
                     "--from", "emotion=flat", "--style", "emotion=wide", "-o", str(out)]) == 0
        b = read_clip(out)
        assert b.names == a.names and b.n_frames == a.n_frames
        assert b.values[:, cols[1]].mean() > a.values[:, cols[1]].mean() + 0.3, method  # the brows rise
        y = b.values[:, [b.names.index(n[0].upper() + n[1:]) for n in ARKIT_52]]
        assert (gap.gap(y)[shut] < CLOSED_GAP).all(), method  # and closed lips stay closed


def test_statistics_need_the_takes_own_style_and_a_file(data, tmp_path, capsys) -> None:
    src = str(data / "flat0.csv")
    assert main(["transfer", src, "--method", "moments", "--statistics", str(data / "stats.json"),
                 "--style", "emotion=wide", "-o", str(tmp_path / "o.csv")]) == 1
    assert "need the take's own style" in capsys.readouterr().err
    assert main(["transfer", src, "--method", "moments", "--from", "emotion=flat", "--style", "emotion=wide",
                 "-o", str(tmp_path / "o.csv")]) == 1
    assert "needs --statistics FILE" in capsys.readouterr().err
    assert main(["transfer", src, "--method", "moments", "--statistics", str(data / "stats.json"),
                 "--from", "emotion=flat", "--style", "emotion=angry", "-o", str(tmp_path / "o.csv")]) == 1
    assert "no label 'angry'" in capsys.readouterr().err
    assert not (tmp_path / "o.csv").exists()


def test_a_reference_take_moves_another_performer_from_their_own_face(data, tmp_path) -> None:
    src, ref = data / "flat0.csv", data / "flat2.csv"
    out = tmp_path / "wide.csv"
    assert main(["transfer", str(src), "--method", "moments", "--statistics", str(data / "stats.json"),
                 "--from", "emotion=flat", "--style", "emotion=wide", "--reference", str(ref),
                 "--reference-style", "emotion=flat", "-o", str(out)]) == 0
    b = read_clip(out).values[:, read_clip(out).names.index("BrowInnerUp")]
    assert b.mean() > 0.5


def test_closures_kept_once_per_take_on_the_speech_controls(data, tmp_path, capsys) -> None:
    # the jaw closes the lips here: per take, the wide style's open jaw is blended back by one share on
    # the speech controls, so the jaw stays an affine function of the input and at least 90% of the
    # closed frames close; the brows (not speech) keep the style's values
    src = data / "flat0.csv"
    gap = lip_gap_model(BlendshapeMesh.load(default_mesh_dir()), ARKIT_52)
    a = read_clip(src)
    x = a.values[:, [a.names.index(n[0].upper() + n[1:]) for n in ARKIT_52]]
    shut = gap.gap(x) < CLOSED_GAP
    outs = {}
    for how in ("frame", "take"):
        out = tmp_path / f"{how}.csv"
        assert main(["transfer", str(src), "--method", "moments", "--closures", how, "--statistics",
                     str(data / "stats.json"), "--from", "emotion=flat", "--style", "emotion=wide",
                     "-o", str(out)]) == 0
        b = read_clip(out)
        outs[how] = b.values[:, [b.names.index(n[0].upper() + n[1:]) for n in ARKIT_52]]
    jaw, brow = ARKIT_52.index("jawOpen"), ARKIT_52.index("browInnerUp")
    take, frame = outs["take"], outs["frame"]
    assert (gap.gap(take)[shut] < CLOSED_GAP).mean() >= 0.9
    assert np.corrcoef(x[:, jaw], take[:, jaw])[0, 1] > 0.999  # one share for the take: affine in the input
    assert np.allclose(take[:, brow], frame[:, brow], atol=1e-6)
    assert not np.allclose(take[:, jaw], frame[:, jaw], atol=1e-3)
    assert main(["transfer", str(src), "--model", str(tmp_path / "none.onnx"), "--closures", "take",
                 "--style", "emotion=wide", "-o", str(tmp_path / "m.csv")]) == 1
    assert "--closures sets how --method keeps closed lips closed" in capsys.readouterr().err
