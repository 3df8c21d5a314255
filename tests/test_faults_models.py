"""Faults of models and datasets: model cards and ``meta.json`` files with fields of the wrong
type or range, cards edited after export (the card is covered by the model's hash), graphs that
do not keep the card's contract, and onnxruntime's own failures.

Each is refused in one line naming the file and the field or what is wrong, exit status 1,
before anything is written.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper
from test_faults import one_line_error
from test_train_trainer import TINY, write_synthetic_store

from facts.cli import main
from facts.datasets.store import fingerprint, open_dataset
from facts.devkit.tiny_models import make_checkpoint
from facts.export.backends import open_generator
from facts.export.model_card import METADATA_KEY, card_from_onnx, embed_card
from facts.export.onnx_export import export_onnx
from facts.toolkit.errors import FactsError, FormatError

TAKE = "livelinkface/S07-001.csv"


@pytest.fixture(scope="module")
def export(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("export")
    return export_onnx(make_checkpoint(d / "g.safetensors"), d / "g.onnx").path


def edited(export: Path, out: Path, change: Callable[[dict], None]) -> Path:
    """``export`` with its embedded card changed by ``change`` (as a text editor would: not resealed)."""
    model = onnx.load(str(export))
    entry = next(p for p in model.metadata_props if p.key == METADATA_KEY)
    card = json.loads(entry.value)
    change(card)
    entry.value = json.dumps(card)
    out.write_bytes(model.SerializeToString())
    return out


def transfer(model: Path, take: Path, out: Path) -> list[str]:
    return ["transfer", str(take), "--model", str(model), "--style", "emotion=happy,actor=A", "-o", str(out)]


def _set(key: str, value) -> Callable[[dict], None]:
    def change(card: dict) -> None:
        if value is _MISSING:
            del card[key]
        else:
            card[key] = value
    return change


_MISSING = object()


# -- card fields of the wrong type or range ----------------------------------------------------------------

@pytest.mark.parametrize("key,value,message", [
    ("fps", 0, "field 'fps' must be a number above 0 and at most 1000, got 0"),
    ("fps", "sixty", "field 'fps' must be a number above 0 and at most 1000, got \"sixty\""),
    ("fps", 1e9, "field 'fps' must be a number above 0 and at most 1000, got 1000000000.0"),
    ("style_axes", 5, "field 'style_axes' must be a list, got 5"),
    ("controls", _MISSING, "field 'controls' is missing"),
    ("rig", "nosuchrig", "field 'rig' must be one of arkit, metahuman, custom"),
    ("version", 1, "a model card of version 1"),
    ("closures", _MISSING, "a model card of version 5 without its 'closures' field"),
    ("jitter", _MISSING, "a model card of version 5 without its 'jitter' field"),
    ("jitter", {"band_frames": 1, "scope": "take"}, "field 'jitter.band_frames' must be"),
    ("jitter", {"band_frames": 5}, "a model card of version 5 whose 'jitter' field lacks its 'scope'"),
    ("jitter", {"band_frames": 5, "scope": "sideways"}, "field 'jitter.scope' must be one of take, control"),
    ("closures", {"take_quantile": 0.9, "controls": ["jawOpen", "lipBite"]},
     "field 'closures' names controls the model does not have: lipBite"),
])
def test_a_card_field_of_the_wrong_kind_is_one_line(export, samples, tmp_path, capsys, key, value, message):
    bad = edited(export, tmp_path / "m.onnx", _set(key, value))
    with pytest.raises(FormatError, match="m.onnx: ") as e:
        open_generator(bad)
    assert message in str(e.value)
    for argv, cmd in ((["info", str(bad)], "info"), (transfer(bad, samples / TAKE, tmp_path / "o.csv"), "transfer")):
        assert main(argv) == 1
        assert message in one_line_error(capsys, cmd)
    assert not (tmp_path / "o.csv").exists()


# -- cards edited after export --------------------------------------------------------------------------------

def _swap(card: dict) -> None:
    c = card["controls"]
    c[0], c[1] = c[1], c[0]


def _rename(card: dict) -> None:
    card["style_axes"][0]["labels"] = ["sad", "neutral", "happy"]


@pytest.mark.parametrize("change", [_swap, _set("fps", 30), _rename], ids=["swapped", "fps", "labels"])
def test_an_edited_card_no_longer_matches_its_model(export, samples, tmp_path, capsys, change):
    bad = edited(export, tmp_path / "m.onnx", change)
    with pytest.raises(FormatError, match="the model card does not match the model"):
        open_generator(bad)
    assert main(transfer(bad, samples / TAKE, tmp_path / "o.csv")) == 1
    assert "m.onnx: the model card does not match the model" in one_line_error(capsys, "transfer")
    assert main(["info", str(bad)]) == 1
    assert "does not match the model" in one_line_error(capsys, "info")


def test_a_duplicated_control_is_refused_by_the_schema(export, tmp_path):
    def dup(card: dict) -> None:
        card["controls"][1] = card["controls"][0]
    with pytest.raises(FormatError, match="field 'controls' holds \"eyeBlinkLeft\" twice"):
        open_generator(edited(export, tmp_path / "m.onnx", dup))


def test_a_card_moved_onto_another_graph_does_not_match(export, tmp_path):
    other = export_onnx(make_checkpoint(tmp_path / "h.safetensors", seed=1), tmp_path / "h.onnx").path
    card = card_from_onnx(export)
    model = onnx.load(str(other))
    next(p for p in model.metadata_props if p.key == METADATA_KEY).value = json.dumps(card)
    (tmp_path / "moved.onnx").write_bytes(model.SerializeToString())
    with pytest.raises(FormatError, match="does not match the model"):
        open_generator(tmp_path / "moved.onnx")
    open_generator(other)


def test_an_unedited_export_still_opens_and_the_card_beside_it_is_the_same(export):
    card = card_from_onnx(export)
    assert card == json.loads(export.with_suffix(".json").read_text())
    assert card["version"] == 5 and len(card["model_sha256"]) == 64
    assert card["closures"] is None and card["jitter"] is None  # the paper's G keeps neither itself
    assert open_generator(export).run(np.zeros((1, 5, 52)), np.eye(5)[None, 0]).shape == (1, 5, 52)


def test_older_cards_still_open_without_saying_what_they_lack(export, tmp_path, capsys):
    card = card_from_onnx(export)
    v2 = {k: v for k, v in card.items() if k not in ("closures", "jitter", "model_sha256")}
    (tmp_path / "v2.onnx").write_bytes(embed_card(export.read_bytes(), {**v2, "version": 2}))
    v3 = {k: v for k, v in card.items() if k not in ("jitter", "model_sha256")}
    (tmp_path / "v3.onnx").write_bytes(embed_card(export.read_bytes(), {**v3, "version": 3}))
    v4 = {k: v for k, v in card.items() if k != "model_sha256"}  # version 4 kept the jitter per control, unsaid
    (tmp_path / "v4.onnx").write_bytes(embed_card(export.read_bytes(), {**v4, "version": 4,
                                                                        "jitter": {"band_frames": 5}}))
    gen = open_generator(tmp_path / "v2.onnx")
    assert gen.closures is None and card_from_onnx(tmp_path / "v2.onnx")["version"] == 2
    assert card_from_onnx(tmp_path / "v3.onnx")["version"] == 3
    for model, said in ((export, ["closed lips: not kept by the model itself", "jitter: as the model transfers it"]),
                        (tmp_path / "v2.onnx", ["closed lips: not said (a model card of version 2",
                                                "jitter: not said (a model card of version 2"]),
                        (tmp_path / "v3.onnx", ["closed lips: not kept",
                                                "jitter: not said (a model card of version 3"]),
                        (tmp_path / "v4.onnx", ["jitter: each control's kept at the input's (5-frame band)"])):
        assert main(["info", str(model)]) == 0
        out = capsys.readouterr().out
        assert all(s in out for s in said), out


# -- graphs that do not keep the card's contract; onnxruntime's failures ----------------------------------------

def _graph(nodes, output_shape=("b", "t", 52), width: int = 52, output: str = "controls_out", inits=()) -> bytes:
    g = helper.make_graph(
        nodes, "g",
        [helper.make_tensor_value_info("controls", TensorProto.FLOAT, ["b", "t", width]),
         helper.make_tensor_value_info("style", TensorProto.FLOAT, ["b", 5])],
        [helper.make_tensor_value_info(output, TensorProto.FLOAT, list(output_shape))], list(inits))
    model = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model.SerializeToString()


def _with_card(export: Path, out: Path, graph: bytes) -> Path:
    """``graph`` carrying ``export``'s card, sealed for it (its hash matches: only the graph is wrong)."""
    card = {k: v for k, v in card_from_onnx(export).items() if k != "model_sha256"}
    out.write_bytes(embed_card(graph, card))
    return out


def test_a_graph_without_controls_out_is_refused(export, tmp_path):
    bad = _with_card(export, tmp_path / "m.onnx", _graph([helper.make_node("Identity", ["controls"], ["y"])],
                                                         output="y"))
    with pytest.raises(FormatError, match="m.onnx: the model has no 'controls_out' output"):
        open_generator(bad)


def test_a_card_whose_counts_differ_from_the_graph_is_refused(export, tmp_path):
    bad = _with_card(export, tmp_path / "m.onnx", _graph([helper.make_node("Identity", ["controls"], ["controls_out"])],
                                                         output_shape=("b", "t", 51), width=51))
    with pytest.raises(FormatError, match="'controls' holds 51 values per frame but its card says 52"):
        open_generator(bad)


def test_one_frame_broadcast_over_all_is_refused(export, samples, tmp_path, capsys):
    mean = helper.make_node("ReduceMean", ["controls"], ["controls_out"], axes=[0, 1], keepdims=1)
    bad = _with_card(export, tmp_path / "m.onnx", _graph([mean], output_shape=(1, 1, 52)))
    assert main(transfer(bad, samples / TAKE, tmp_path / "o.csv")) == 1
    assert "the model gives output of shape [1, 1, 52] for input of shape [1, " in one_line_error(capsys, "transfer")
    assert not (tmp_path / "o.csv").exists()


def test_an_allocation_onnxruntime_cannot_make_is_one_line(export, samples, tmp_path, capsys):
    shape = numpy_helper.from_array(np.array([1 << 16, 1 << 16, 1 << 12], np.int64), "shape")  # 2**44 floats
    nodes = [helper.make_node("ConstantOfShape", ["shape"], ["big"],
                              value=numpy_helper.from_array(np.zeros(1, np.float32))),
             helper.make_node("ReduceSum", ["big"], ["s"], keepdims=0),
             helper.make_node("Add", ["controls", "s"], ["controls_out"])]
    bad = _with_card(export, tmp_path / "m.onnx", _graph(nodes, inits=[shape]))
    assert main(transfer(bad, samples / TAKE, tmp_path / "o.csv")) == 1
    line = one_line_error(capsys, "transfer")
    assert "m.onnx: onnxruntime cannot run the model: " in line and "Failed to allocate memory" in line
    assert "onnxruntime_src" not in line and not (tmp_path / "o.csv").exists()


def test_a_graph_onnxruntime_cannot_load_says_why(export, tmp_path):
    unknown = helper.make_node("NoSuchOp", ["controls"], ["controls_out"])
    bad = _with_card(export, tmp_path / "m.onnx", _graph([unknown]))
    with pytest.raises(FormatError, match="onnxruntime cannot load it: .*NoSuchOp") as e:
        open_generator(bad)
    assert "(Fail)" not in str(e.value)


# -- meta.json fields -----------------------------------------------------------------------------------------------

@pytest.fixture
def store(tmp_path) -> Path:
    return write_synthetic_store(tmp_path / "ds", n_takes=6, frames=60)


def _edit_meta(store: Path, change: Callable[[dict], None], resign: bool = True) -> None:
    meta = json.loads((store / "meta.json").read_text())
    change(meta)
    if resign:  # as a build would: only the field itself is wrong
        meta["fingerprint"] = fingerprint(meta)
    (store / "meta.json").write_text(json.dumps(meta))


@pytest.mark.parametrize("key,value,message", [
    ("fps", "x", "meta.json field 'fps' must be a number above 0 and at most 1000, got \"x\""),
    ("fps", 0, "meta.json field 'fps' must be a number above 0 and at most 1000, got 0"),
    ("style_axes", 7, "meta.json field 'style_axes' must be a list, got 7"),
    ("window", -3, "meta.json field 'window' must be a whole number at least 1"),
    ("n_style_codes", 1e9, "meta.json field 'n_style_codes' is 1000000000.0 but the style axes make a code of 3"),
])
def test_a_meta_field_of_the_wrong_kind_is_one_line(store, tmp_path, capsys, key, value, message):
    _edit_meta(store, _set(key, value))
    assert main(["dataset-info", str(store)]) == 1
    assert message in one_line_error(capsys, "dataset-info")
    run = tmp_path / "r"
    assert main(["train", "viseme", "--data", str(store), "--run", str(run), *TINY, "steps=2", "threads=1"]) == 1
    assert message in one_line_error(capsys, "train")
    assert not run.exists()


def test_an_edited_meta_no_longer_gives_its_fingerprint(store):
    _edit_meta(store, _set("fps", 30), resign=False)
    open_dataset(store, verify=False)  # a plausible value: only the fingerprint tells
    with pytest.raises(FactsError, match="meta.json: damaged dataset: its content differs from its fingerprint"):
        open_dataset(store)


def test_keeping_the_jitter_of_a_generator_without_the_statistics_is_one_line(tmp_path, capsys):
    ckpt = make_checkpoint(tmp_path / "paper.safetensors")  # the paper's G: no statistical base
    assert main(["export-onnx", str(ckpt), "-o", str(tmp_path / "g.onnx"), "--keep-jitter"]) == 1
    assert "--keep-jitter is for a generator on the statistics (net.base = moments" in one_line_error(
        capsys, "export-onnx")
    assert not list(tmp_path.glob("g*.onnx"))
