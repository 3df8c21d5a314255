"""facts evaluate: metric primitives, paired ground truth, the evaluator and its files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from facts.cli import main
from facts.datasets.store import open_dataset
from facts.evaluation.baselines import BASELINES, StyleStats, take_baselines
from facts.evaluation.metrics import CLOSED_GAP, agreement, closure_stats, jitter_abs, lip_gap_model, mae
from facts.evaluation.models import Classifier, open_model
from facts.evaluation.paired import Pairs
from facts.evaluation.report import read_metrics, summary_lines, write_metrics
from facts.evaluation.runner import evaluate
from facts.phonemes.visemes import BILABIAL
from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
from facts.toolkit.errors import FactsError, SchemaVersionError
from facts.train.checkpoint import save_checkpoint
from facts.train.networks import NetSpec, build_network
from facts.train.trainer import data_info


@pytest.fixture(scope="module")
def mesh() -> BlendshapeMesh:
    return BlendshapeMesh.load(default_mesh_dir())


def test_jitter_abs_is_zero_on_straight_lines_and_counts_kinks() -> None:
    t = np.linspace(0, 1, 50)[:, None]
    assert jitter_abs(np.hstack([t, 2 * t + 1])) == pytest.approx(0.0, abs=1e-12)
    x = np.zeros((5, 1))
    x[2] = 1.0  # second differences 1, -2, 1
    assert jitter_abs(x) == pytest.approx(4 / 3)
    assert jitter_abs(np.ones((2, 3))) == 0.0


def test_mae_and_agreement() -> None:
    assert mae(np.zeros((2, 2)), np.full((2, 2), 0.5)) == pytest.approx(0.5)
    assert agreement(np.array([1, 2, 3]), np.array([1, 0, 3])) == (2, 3)
    with pytest.raises(ValueError):
        mae(np.zeros(3), np.zeros(4))


def test_lip_gap_model_equals_the_mesh_gap(mesh: BlendshapeMesh) -> None:
    names = ("jawOpen", "mouthClose", "mouthLowerDownLeft", "mouthUpperUpRight", "mouthFunnel", "HeadYaw")
    model = lip_gap_model(mesh, names)
    w = np.random.default_rng(3).uniform(0, 1, (40, len(names))).astype(np.float32)
    w[:5] = 0.0  # the rest pose
    expected = mesh.midline_lip_gap(mesh.apply(w, names))
    np.testing.assert_allclose(model.gap(w), expected, atol=1e-6)
    assert model.coef[names.index("HeadYaw")] == 0.0
    assert model.coef[names.index("jawOpen")] > 0  # opening the jaw parts the lips
    wide = np.zeros((1, len(names)), np.float32)
    wide[0, 0] = 1.0
    assert model.gap(wide)[0] > CLOSED_GAP


def test_closure_stats_counts_frames_and_spans() -> None:
    p = BILABIAL
    visemes = np.array([0, p, p, p, 7, p, p, 0, p])
    gap = np.array([9, 9, 1, 9, 9, 9, 9, 0, 2]) * 1e-3  # millimetres to metres
    # spans: [1,4) closes at 2; [5,7) never; [8,9) closes
    c = closure_stats(gap, visemes)
    assert c == {"frames": 6, "closed_frames": 2, "spans": 3, "closed_spans": 2}


# --- a tiny paired corpus, built through the real CLI -------------------------------------------


def _checkpoint(path: Path, store, kind: str, identity: bool = False, seed: int = 0, config=None) -> Path:
    torch.manual_seed(seed)
    sizes = tuple(len(labels) for _, labels in store.style_axes)
    net_kind = {"stargan": "generator", "viseme": "viseme", "style": "style"}[kind]
    net = build_network(NetSpec(kind=net_kind, n_controls=len(store.control_names), axis_sizes=sizes,
                                hidden=8, enc_blocks=1, dec_blocks=1))
    if identity:  # G(x, s) = x exactly: the skip connection alone
        with torch.no_grad():
            net.out.weight.zero_()
            net.out.bias.zero_()
    return save_checkpoint(path, kind, {net_kind: net}, data_info(store), dict(config or {"window": 30}), step=1)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("eval")
    assert main(["synth", "-o", str(root / "corpus"), "--sentences", "2", "--actors", "2",
                 "--emotions", "neutral,happy", "--workers", "1"]) == 0
    manifest = root / "corpus" / "manifest.csv"
    assert main(["align", "--manifest", str(manifest), "--source", "textgrid"]) == 0
    assert main(["build-dataset", str(manifest), "-o", str(root / "data"), "--holdout-sentences", "1"]) == 0
    store = open_dataset(root / "data")
    v = _checkpoint(root / "v.safetensors", store, "viseme", seed=1)
    e = _checkpoint(root / "e.safetensors", store, "style", seed=2)
    cfg = {"window": 30, "viseme_checkpoint": str(v), "style_checkpoint": str(e)}
    return {
        "root": root, "data": root / "data", "v": v, "e": e,
        "identity": _checkpoint(root / "g_id.safetensors", store, "stargan", identity=True, config=cfg),
        "random": _checkpoint(root / "g_rand.safetensors", store, "stargan", seed=3, config=cfg),
    }


def test_pairs_map_frames_through_the_warps(corpus: dict[str, Path]) -> None:
    store = open_dataset(corpus["data"])
    pairs = Pairs(store)
    assert pairs.available
    row = int(store.takes.in_split("val")[0])
    n = int(store.takes.length[row])
    np.testing.assert_array_equal(pairs.frames(row, row), np.arange(n))
    other_style = store.takes.styles[row].copy()
    other_style[0] = 1 - other_style[0]
    partner = pairs.partner(row, other_style)
    assert partner is not None and partner != row
    assert store.takes.pair_group[partner] == store.takes.pair_group[row]
    idx = pairs.frames(row, partner)
    assert len(idx) == n and (np.diff(idx) >= 0).all()
    assert idx[0] == 0 and idx[-1] == store.takes.length[partner] - 1


def test_mean_shift_is_antisymmetric(corpus: dict[str, Path]) -> None:
    store = open_dataset(corpus["data"])
    stats = StyleStats.from_store(store)
    a, b = np.array([0, 0]), np.array([0, 1])
    x = np.tile(store.mean, (3, 1))  # the training mean: no shift runs it out of the range
    shift = lambda s, t: stats.output("mean_shift", x, s, t) - x  # noqa: E731
    np.testing.assert_allclose(shift(a, a), 0.0)
    low, high = stats.statistics.low, stats.statistics.high
    inside = lambda y: (y > low + 1e-6) & (y < high - 1e-6)  # noqa: E731  (the range clips the rest)
    free = inside(x + shift(a, b)) & inside(x + shift(b, a))
    assert free.mean() > 0.5
    np.testing.assert_allclose(shift(a, b)[free], -shift(b, a)[free], atol=1e-6)
    assert np.abs(shift(a, b)).max() > 0


def test_take_baselines_by_name(corpus: dict[str, Path]) -> None:
    store = open_dataset(corpus["data"])
    row = int(store.takes.in_split("val")[0])
    take, n = store.takes.take[row], int(store.takes.length[row])
    axis, labels = store.style_axes[1]
    here = labels[int(store.takes.styles[row][1])]
    there = next(label for label in labels if label != here)
    out = take_baselines(store, take, {axis: there})
    assert set(out) == set(BASELINES) and all(v.shape[0] == n for v in out.values())
    target = store.takes.styles[row].copy()
    target[1] = list(labels).index(there)
    stats = StyleStats.from_store(store)
    np.testing.assert_allclose(out["mean_shift"], stats.output("mean_shift", out["unchanged"], store.takes.styles[row],
                                                               target))
    assert np.abs(out["mean_shift"] - out["unchanged"]).max() > 0
    with pytest.raises(FactsError, match="no label 'bored'"):
        take_baselines(store, take, {axis: "bored"})
    with pytest.raises(FactsError, match="no take"):
        take_baselines(store, "nope", {})


def test_jitter_ratio_pooled_over_frames_and_per_transfer(corpus: dict[str, Path]) -> None:
    # A generator that gives every output the same jitter: each transfer's ratio is that jitter
    # over its own source's, while the pooled ratio is over the sources' frame-weighted jitter.
    import dataclasses

    store = open_dataset(corpus["data"])
    identity = open_model(corpus["identity"]).generator
    level = 2e-3

    def same_jitter(controls: np.ndarray, style: np.ndarray) -> np.ndarray:
        return np.stack([c.mean(0) + (c - c.mean(0)) * (level / jitter_abs(c)) for c in controls]).astype(np.float32)

    g = dataclasses.replace(identity, _run=same_jitter)
    tr = evaluate(g, store, "val").metrics["transferred"]
    sources = []
    for row in store.takes.in_split("val"):
        lo, n = int(store.takes.offset[row]), int(store.takes.length[row])
        sources.append((jitter_abs(np.array(store.frames[lo : lo + n], np.float32)), n))
    per = [level / j for j, _ in sources]
    pooled = level / (sum(j * n for j, n in sources) / sum(n for _, n in sources))
    assert tr["jitter_ratio_per_transfer"] == pytest.approx(float(np.mean(per)), rel=1e-3)
    assert tr["jitter_ratio"] == pytest.approx(pooled, rel=1e-3)
    assert abs(tr["jitter_ratio_per_transfer"] - tr["jitter_ratio"]) > 1e-3


def test_identity_generator_scores_as_the_unchanged_input(corpus: dict[str, Path]) -> None:
    store = open_dataset(corpus["data"])
    mut = open_model(corpus["identity"])
    v = Classifier(corpus["v"], "viseme", store.control_names)
    e = Classifier(corpus["e"], "style", store.control_names)
    res = evaluate(mut.generator, store, "val", v, e)
    m, cap, tr = res.metrics, res.metrics["captured"], res.metrics["transferred"]
    assert m["takes"] == 4 and m["transfers"] == 8  # every val take to the other label of 2 axes
    # the exported graph clamps to the training range, so held-out takes move a hair
    assert tr["mouth_error"] == pytest.approx(0.0, abs=1e-3)
    assert tr["cycle_error"] == pytest.approx(0.0, abs=1e-3)
    assert tr["jitter_ratio"] == pytest.approx(1.0, abs=1e-2)
    assert tr["jitter_ratio_per_transfer"] == pytest.approx(1.0, abs=1e-2)
    assert tr["viseme_agreement"] == pytest.approx(1.0)
    assert tr["bilabial_closure"] == pytest.approx(cap["bilabial_closure"])
    assert tr["viseme_audio_agreement"] == pytest.approx(cap["viseme_audio_agreement"])
    # two labels per axis: E names the target on an unchanged take exactly when it is wrong on the real one
    assert tr["style_acc"] == pytest.approx(1.0 - cap["style_acc"])
    paired = m["paired"]
    assert paired["pairs"] == 8
    assert paired["model"]["face"] == pytest.approx(paired["unchanged"]["face"], abs=1e-3)
    assert paired["mean_shift"]["face"] != pytest.approx(paired["unchanged"]["face"])
    assert paired["moment_matching"]["face"] != pytest.approx(paired["unchanged"]["face"])
    # the face's error, and where it lies: mouth (28 ARKit controls), eyes (14), brows (5)
    assert list(paired["model"]) == ["face", "mouth", "eyes", "brows", "face_by_axis"]
    for what in ("unchanged", "moment_matching"):
        e = paired[what]
        # one transfer per take on each axis, so the face's error is the mean of the two axes'
        assert set(e["face_by_axis"]) == {"actor", "emotion"}
        assert e["face"] == pytest.approx(sum(e["face_by_axis"].values()) / 2)
        assert min(e["mouth"], e["eyes"], e["brows"]) > 0
        assert 28 * e["mouth"] + 14 * e["eyes"] + 5 * e["brows"] <= 52 * e["face"] + 1e-9
    # content kept: the identity keeps it all, as does the unchanged-input baseline
    assert (tr["jaw_correlation"] == pytest.approx(1.0, abs=1e-3)
            and tr["mouth_correlation"] == pytest.approx(1.0, abs=1e-3))
    assert tr["closures_kept"] == pytest.approx(1.0, abs=0.05)
    base = m["baselines"]
    assert set(base) == set(BASELINES)
    assert base["unchanged"]["jaw_correlation"] == pytest.approx(1.0) and base["unchanged"]["closures_kept"] == 1.0
    assert base["unchanged"]["style_acc"] == pytest.approx(1.0 - cap["style_acc"])
    assert base["unchanged"]["cycle_error"] is None and base["unchanged"]["mouth_error"] == 0.0
    # the mean shift moves every frame alike: only clipping and closure keeping bend the correlations
    assert base["mean_shift"]["mouth_correlation"] > 0.9
    # every output is judged by E and both statistical judges; the identity is judged as the unchanged input
    assert set(tr["judged_target"]) == {"E", "levels", "dynamics", "spectrum"}
    assert tr["judged_target"] == pytest.approx(base["unchanged"]["judged_target"])
    assert tr["judged_target_lowest"] == min(tr["judged_target"].values())
    assert set(cap["judged_target"]) == {"E", "levels", "dynamics", "spectrum"}
    # the identity keeps every content count but is judged the target no more than the unchanged input
    assert m["verdict"]["outcome"] in ("beaten", "trade-off") and m["verdict"]["beats_statistics"] is False
    assert 0 < base["moment_matching"]["jaw_correlation"] <= 1.0 + 1e-9
    assert all(base[b]["style_acc_per_axis"].keys() == {"actor", "emotion"} for b in base)
    acc = m["confusion"]["emotion"]["transfer_accuracy"]
    assert len(acc) == 2 and all(v is not None for r in acc for v in r)
    assert res.example is not None and res.example.truth is not None


def test_cli_writes_metrics_and_report(corpus: dict[str, Path], tmp_path: Path, capsys) -> None:
    out = tmp_path / "rep"
    assert main(["evaluate", str(corpus["random"]), str(corpus["data"]), "-o", str(out), "--no-pictures"]) == 0
    printed = capsys.readouterr().out
    assert "style accuracy (E, per window)" in printed and "baseline: unchanged input" in printed
    assert "judged the target: dynamics judge" in printed
    assert "whole face by the axis that changed:" in printed and "  emotion changed: model 0." in printed
    m = read_metrics(out / "metrics.json")
    assert m["schema"] == "facts.metrics" and m["version"] == 4
    assert m["verdict"]["line"].startswith(("the model", "neither")) and m["verdict"]["line"] in printed
    assert m["viseme_classifier"] == str(corpus["v"])  # found through the run's configuration
    assert m["transferred"]["cycle_error"] > 0
    assert (out / "report.md").read_text(encoding="utf-8").startswith("# facts evaluate")


def test_metrics_file_refuses_unknown_versions(tmp_path: Path) -> None:
    p = write_metrics(tmp_path / "metrics.json", {"x": float("nan"), "takes": np.int64(3)})
    doc = json.loads(p.read_text())
    assert doc["x"] is None and doc["takes"] == 3
    doc["version"] = 1
    p.write_text(json.dumps(doc))
    assert read_metrics(p)["takes"] == 3  # version 1 files are still read
    doc["version"] = 5
    p.write_text(json.dumps(doc))
    with pytest.raises(SchemaVersionError):
        read_metrics(p)
    p.write_text("{}")
    with pytest.raises(FactsError):
        read_metrics(p)


def test_summary_lines_show_missing_values_as_dashes() -> None:
    metrics = {"takes": 1, "split": "val", "frames": 10, "transfers": 2,
               "captured": {"style_acc": None}, "transferred": {"style_acc": 0.5}, "paired": None}
    lines = summary_lines(metrics)
    row = next(line for line in lines if line.startswith("style accuracy"))
    assert row.split()[-2:] == ["-", "0.500"]


def test_wrong_classifier_kind_is_an_error(corpus: dict[str, Path]) -> None:
    store = open_dataset(corpus["data"])
    with pytest.raises(FactsError, match="expected a style checkpoint"):
        Classifier(corpus["v"], "style", store.control_names)


def _foreign_viseme(path: Path, store, controls: tuple[str, ...],
                    rig: str | None = None) -> tuple[Path, torch.nn.Module]:
    """A V of another dataset of the same rig: other controls (a subset, reordered), its own statistics."""
    import dataclasses

    torch.manual_seed(5)
    net = build_network(NetSpec(kind="viseme", n_controls=len(controls), hidden=8, enc_blocks=1, dec_blocks=1))
    n = len(controls)
    info = dataclasses.replace(data_info(store), controls=controls, rig=rig or str(store.rig),
                               mean=np.linspace(0.0, 0.2, n, dtype=np.float32),
                               std=np.linspace(0.1, 0.3, n, dtype=np.float32),
                               minimum=np.zeros(n, np.float32), maximum=np.ones(n, np.float32))
    return save_checkpoint(path, "viseme", {"viseme": net.eval()}, info, {"window": 30}, step=1), net.eval()


def test_evaluate_feeds_a_foreign_viseme_classifier_by_name(corpus: dict[str, Path], tmp_path: Path) -> None:
    store = open_dataset(corpus["data"])
    names = tuple(store.control_names)
    theirs = tuple(reversed(names[: len(names) // 2]))
    path, net = _foreign_viseme(tmp_path / "v-foreign.safetensors", store, theirs)
    v = Classifier(path, "viseme", names, str(store.rig), float(store.fps))
    row = int(store.takes.in_split("val")[0])
    lo, n = int(store.takes.offset[row]), int(store.takes.length[row]) // 30 * 30
    x = np.asarray(store.frames[lo : lo + n], np.float32)
    cols = [names.index(c) for c in theirs]
    own = (x[:, cols] - np.linspace(0.0, 0.2, len(cols), dtype=np.float32)) / np.linspace(0.1, 0.3, len(cols),
                                                                                          dtype=np.float32)
    with torch.no_grad():
        expected = net(torch.from_numpy(own.reshape(-1, 30, len(cols))))[0].argmax(-1).reshape(-1).numpy()
    np.testing.assert_array_equal(v.viseme_ids(x), expected)
    res = evaluate(open_model(corpus["identity"]).generator, store, "val", v, None, max_takes=1)
    assert res.metrics["transferred"]["viseme_agreement"] == pytest.approx(1.0, abs=0.02)
    out = tmp_path / "rep"
    assert main(["evaluate", str(corpus["identity"]), str(corpus["data"]), "--viseme", str(path), "--max-takes", "1",
                 "--no-pictures", "-o", str(out)]) == 0
    assert read_metrics(out / "metrics.json")["viseme_classifier"] == str(path)


@pytest.mark.parametrize("controls, rig, message", [
    (("jawOpen", "cheekWobble"), None,
     r"the model under test lacks 1 control\(s\) this viseme classifier reads: cheekWobble$"),
    (("jawOpen",), "metahuman", r"this viseme classifier reads rig 'metahuman' \(1 controls\)"),
])
def test_evaluate_refuses_a_viseme_classifier_that_does_not_fit_in_one_line(
        corpus: dict[str, Path], tmp_path: Path, controls, rig, message) -> None:
    store = open_dataset(corpus["data"])
    path, _ = _foreign_viseme(tmp_path / "v-bad.safetensors", store, controls, rig)
    with pytest.raises(FactsError, match=message) as e:
        Classifier(path, "viseme", tuple(store.control_names), str(store.rig), float(store.fps))
    assert "\n" not in str(e.value)
