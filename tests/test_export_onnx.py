"""ONNX export: parity, dynamic axes, streaming, clamping, model cards and versions."""

from __future__ import annotations

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from facts.cli import main
from facts.devkit.tiny_models import make_checkpoint
from facts.export.backends import open_generator
from facts.export.graph import graph_for
from facts.export.model_card import card_from_onnx
from facts.export.onnx_export import PARITY_CASES, example_inputs, export_onnx
from facts.toolkit.errors import FactsError, FormatError
from facts.train.checkpoint import load_checkpoint


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    d = tmp_path_factory.mktemp("ckpt")
    return {k: make_checkpoint(d / f"{k}.safetensors", k) for k in ("stargan", "viseme", "style")}


def _sess(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def test_generator_export_parity_card_and_metadata(ckpts, tmp_path):
    res = export_onnx(ckpts["stargan"], tmp_path / "gen.onnx")
    assert res.path.name == "gen.v1.onnx" and res.card_path.name == "gen.v1.json"
    card = json.loads(res.card_path.read_text())
    assert card == card_from_onnx(res.path)
    assert card["schema"] == "facts.model-card" and card["export_version"] == 1
    assert card["controls"][0] == "eyeBlinkLeft" and len(card["controls"]) == 52
    assert [(a["name"], a["offset"], a["size"]) for a in card["style_axes"]] == [("emotion", 0, 3), ("actor", 3, 2)]
    assert {(c["batch"], c["frames"]) for c in card["parity"]["cases"]} == set(PARITY_CASES)
    assert card["parity"]["max_abs_error"] <= 1e-4
    model = onnx.load(str(res.path))
    assert model.opset_import[0].version == 17
    assert {p.key for p in model.metadata_props} >= {"facts.model_card", "facts.export_version"}
    assert [i.name for i in model.graph.input] == ["controls", "style"]


def test_dynamic_lengths_other_than_example_and_clamping(ckpts, tmp_path):
    res = export_onnx(ckpts["stargan"], tmp_path / "gen.onnx")
    sess = _sess(res.path)
    ckpt = load_checkpoint(ckpts["stargan"])
    graph, io_ = graph_for(ckpt, "generator")
    for batch, frames in ((2, 7), (1, 333)):
        feeds = example_inputs(ckpt, io_, batch, frames, seed=5)
        feeds["controls"] = feeds["controls"] * 4 - 1.5  # far outside the training range
        out = sess.run(["controls_out"], feeds)[0]
        assert out.shape == (batch, frames, 52)
        assert out.min() >= 0.0 and out.max() <= 1.0
        with torch.no_grad():
            ref = graph(torch.from_numpy(feeds["controls"]), torch.from_numpy(feeds["style"])).numpy()
        np.testing.assert_allclose(out, ref, atol=1e-4)


@pytest.mark.parametrize("chunk", [1, 7, 30])
def test_streaming_chunks_reproduce_offline(ckpts, tmp_path, chunk):
    off = export_onnx(ckpts["stargan"], tmp_path / "gen.onnx")
    st = export_onnx(ckpts["stargan"], tmp_path / "stream.onnx", streaming=True)
    assert card_from_onnx(st.path)["streaming"] is True
    ckpt = load_checkpoint(ckpts["stargan"])
    _, io_ = graph_for(ckpt, "generator")
    feeds = example_inputs(ckpt, io_, 1, 90, seed=3)
    whole = _sess(off.path).run(["controls_out"], feeds)[0]
    sess = _sess(st.path)
    state = np.zeros((1, 1, 16), np.float32)
    parts = []
    for t in range(0, 90, chunk):
        y, state = sess.run(["controls_out", "state_out"], {"controls": feeds["controls"][:, t:t + chunk],
                                                       "style": feeds["style"], "state_in": state})
        parts.append(y)
    np.testing.assert_allclose(np.concatenate(parts, axis=1), whole, atol=1e-5)


def test_viseme_and_style_exports(ckpts, tmp_path):
    v = export_onnx(ckpts["viseme"], tmp_path / "vis.onnx", what="viseme")
    logits = _sess(v.path).run(["viseme_logits"], {"controls": np.full((2, 45, 52), 0.2, np.float32)})[0]
    assert logits.shape == (2, 45, 16)
    s = export_onnx(ckpts["style"], tmp_path / "sty.onnx", what="style-classifier")
    logits = _sess(s.path).run(["style_logits"], {"controls": np.full((3, 50, 52), 0.2, np.float32)})[0]
    assert logits.shape == (3, 5)
    with pytest.raises(FactsError, match="no streaming variant"):
        export_onnx(ckpts["style"], tmp_path / "x.onnx", what="style-classifier", streaming=True)
    with pytest.raises(FactsError, match="has no generator"):
        export_onnx(ckpts["viseme"], tmp_path / "x.onnx", what="generator")


def test_versions_increase_and_explicit_versions_need_force(ckpts, tmp_path):
    a = export_onnx(ckpts["stargan"], tmp_path / "g.onnx")
    b = export_onnx(ckpts["stargan"], tmp_path / "g.onnx")
    assert (a.path.name, b.path.name) == ("g.v1.onnx", "g.v2.onnx")
    assert b.card["export_version"] == 2
    before = a.path.read_bytes()
    with pytest.raises(FactsError, match="--force"):
        export_onnx(ckpts["stargan"], tmp_path / "g.v1.onnx")
    assert a.path.read_bytes() == before
    assert export_onnx(ckpts["stargan"], tmp_path / "g.v1.onnx", force=True).card["export_version"] == 1


def test_the_unversioned_name_of_an_export_points_at_its_newest_version(ckpts, tmp_path, capsys):
    for _ in range(2):
        export_onnx(ckpts["stargan"], tmp_path / "g.onnx")
    with pytest.raises(FormatError, match=r"g\.onnx: no such model file; .*newest here is .*g\.v2\.onnx$"):
        open_generator(tmp_path / "g.onnx")
    with pytest.raises(FormatError, match=r"h\.onnx: no such model file$"):
        open_generator(tmp_path / "h.onnx")
    take = tmp_path / "take.csv"
    take.write_text("jawOpen\n0.1\n")
    assert main(["transfer", str(take), "--model", str(tmp_path / "g.onnx"), "--style", "emotion=happy",
                 "-o", str(tmp_path / "out.csv")]) == 1
    assert "newest here is" in capsys.readouterr().err


def test_cli_export_and_not_ours(ckpts, tmp_path, capsys):
    assert main(["export-onnx", str(ckpts["viseme"]), "-o", str(tmp_path / "v.onnx")]) == 0
    out = capsys.readouterr().out
    assert "v.v1.onnx" in out and "parity vs PyTorch" in out
    bogus = tmp_path / "bogus.onnx"
    bogus.write_bytes(b"not onnx")
    with pytest.raises(FormatError, match="not an ONNX model"):
        card_from_onnx(bogus)
    assert main(["export-onnx", str(bogus), "-o", str(tmp_path / "w.onnx")]) == 1
    assert "not a safetensors checkpoint" in capsys.readouterr().err
    assert not list(tmp_path.glob("w*"))


def test_info_describes_exports(ckpts, tmp_path, capsys):
    res = export_onnx(ckpts["stargan"], tmp_path / "g.onnx", streaming=True)
    assert main(["info", str(res.path)]) == 0
    out = capsys.readouterr().out
    assert "facts ONNX export v1 (generator, streaming, opset 17)" in out
    assert "emotion [0:3]: happy, neutral, sad; actor [3:5]: A, B" in out
    assert "inputs: controls, style, state_in  outputs: controls_out, state_out" in out
