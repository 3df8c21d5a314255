"""facts transfer: columns, frame times, formats, strength, backends, batch mode and errors."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from facts.cli import main
from facts.devkit.tiny_models import make_checkpoint
from facts.export.backends import open_generator
from facts.export.onnx_export import export_onnx
from facts.export.transfer import parse_style, style_code, transfer_clip
from facts.toolkit.arkit import LIVE_LINK_FACE_ROTATIONS
from facts.toolkit.clip import Clip
from facts.toolkit.errors import FactsError
from facts.toolkit.formats import read_clip
from facts.toolkit.manifest import write_manifest


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    ckpt = make_checkpoint(d / "stargan.safetensors")
    onnx_path = export_onnx(ckpt, d / "gen.onnx").path
    return ckpt, onnx_path


def test_live_link_face_take_round_trip(models, samples, tmp_path):
    _, onnx_path = models
    src = samples / "livelinkface" / "S07-001.csv"
    out = tmp_path / "happy.csv"
    assert main(["transfer", str(src), "--model", str(onnx_path), "--style", "emotion=happy,actor=A",
                 "-o", str(out)]) == 0
    a, b = read_clip(src), read_clip(out)
    assert b.names == a.names and b.n_frames == a.n_frames and b.fps == a.fps
    assert b.extras.get("timecodes") == a.extras.get("timecodes") or b.start_timecode == a.start_timecode
    rot = [a.index(n) for n in LIVE_LINK_FACE_ROTATIONS]
    np.testing.assert_array_equal(b.values[:, rot], a.values[:, rot])
    shapes = [i for i in range(a.n_controls) if i not in rot]
    assert np.abs(b.values[:, shapes] - a.values[:, shapes]).max() > 1e-3
    assert b.values[:, shapes].min() >= 0.0 and b.values[:, shapes].max() <= 1.0


def test_format_names_the_output_format_only(models, samples, tmp_path):
    _, onnx_path = models
    src = samples / "livelinkface" / "S07-001.csv"
    out = tmp_path / "happy.npz"
    assert main(["transfer", str(src), "--model", str(onnx_path), "--style", "emotion=happy,actor=A",
                 "--format", "npz", "-o", str(out)]) == 0
    a, b = read_clip(src), read_clip(out, format="npz")
    assert b.names == a.names and b.n_frames == a.n_frames


def test_onnx_and_torch_backends_agree(models, samples):
    ckpt, onnx_path = models
    clip = read_clip(samples / "livelinkface" / "S07-001.csv")
    outs = []
    for path, backend in ((onnx_path, "onnx"), (ckpt, "onnx"), (ckpt, "torch")):
        gen = open_generator(path, backend)
        outs.append(transfer_clip(clip, gen, style_code(gen, {"emotion": "sad", "actor": "B"})).values)
    np.testing.assert_allclose(outs[0], outs[1], atol=1e-5)
    np.testing.assert_allclose(outs[0], outs[2], atol=1e-4)


def test_backends_take_read_only_input(models):
    ckpt, onnx_path = models
    x = np.random.default_rng(0).uniform(0, 1, (1, 12, 52)).astype(np.float32)
    x.setflags(write=False)  # as a memory-mapped dataset gives it
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for path, backend in ((onnx_path, "onnx"), (ckpt, "torch")):
            gen = open_generator(path, backend)
            assert gen.run(x, style_code(gen, {"emotion": "sad", "actor": "B"})[None]).shape == x.shape


def test_strength_blends_codes(models):
    gen = open_generator(models[1])
    half = style_code(gen, {"emotion": "happy"}, {"emotion": "neutral", "actor": "A"}, 0.5)
    np.testing.assert_allclose(half, [0.5, 0.5, 0, 1, 0])
    zero = style_code(gen, {"emotion": "happy"}, {"emotion": "neutral", "actor": "A"}, 0.0)
    np.testing.assert_allclose(zero, [0, 1, 0, 1, 0])
    with pytest.raises(FactsError, match="--from actor"):
        style_code(gen, {"emotion": "happy"}, {"emotion": "neutral"}, 0.5)
    with pytest.raises(FactsError, match="between 0 and 1"):
        style_code(gen, {"emotion": "happy", "actor": "A"}, None, 1.5)


def test_clear_errors(models, tmp_path, capsys):
    gen = open_generator(models[1])
    with pytest.raises(FactsError, match="known: happy, neutral, sad"):
        style_code(gen, {"emotion": "hapy", "actor": "A"})
    with pytest.raises(FactsError, match="axes: emotion, actor"):
        style_code(gen, {"mood": "x", "actor": "A"})
    with pytest.raises(FactsError, match="e.g. emotion=happy"):
        parse_style("emotion")
    partial = Clip(np.zeros((10, 3), np.float32), ("jawOpen", "mouthClose", "eyeBlinkLeft"), 60.0)
    with pytest.raises(FactsError, match=r"lacks controls the model needs: eyeLookDownLeft.*\(49 in all\)"):
        transfer_clip(partial, gen, style_code(gen, {"emotion": "happy", "actor": "A"}))
    not_ours = tmp_path / "plain.onnx"
    import onnx
    from onnx import TensorProto, helper
    g = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "g",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])])
    # an opset onnxruntime loads: onnx's own default runs ahead of what onnxruntime supports
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)]), str(not_ours))
    assert main(["transfer", "x.csv", "--model", str(not_ours), "--style", "emotion=happy", "-o", "y.csv"]) == 1
    assert "not a facts model" in capsys.readouterr().err


def test_batch_over_manifest_uses_row_styles(models, tmp_path):
    rng = np.random.default_rng(0)
    from facts.toolkit.arkit import ARKIT_52
    from facts.toolkit.formats import write_clip
    rows = []
    for i, (emo, actor) in enumerate((("neutral", "A"), ("sad", "B"))):
        clip = Clip(rng.uniform(0, 1, (40, 52)).astype(np.float32), ARKIT_52, 60.0)
        write_clip(clip, tmp_path / f"t{i}.npz")
        rows.append({"take": f"t{i}", "animation": f"t{i}.npz", "emotion": emo, "actor": actor})
    write_manifest(tmp_path / "m.csv", rows)
    out = tmp_path / "out"
    assert main(["transfer", str(tmp_path / "m.csv"), "--model", str(models[1]), "--style", "emotion=happy",
                 "--strength", "0.5", "-o", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["t0.npz", "t1.npz"]
    assert read_clip(out / "t1.npz").n_frames == 40


def test_lost_rows_and_untouched_bytes_survive_a_transfer(models, tmp_path):
    from test_real_captures import write_take

    from facts.toolkit.lost import LOST_KEY, lost_spans

    _, onnx_path = models
    src, _ = write_take(tmp_path, n=240, lost=((50, 80),), count="BlendshapeCount", newline="\r\n", drop=(150,))
    out = tmp_path / "happy.csv"
    assert main(["transfer", str(src), "--model", str(onnx_path), "--style", "emotion=happy,actor=A",
                 "-o", str(out)]) == 0
    a, b = src.read_bytes().split(b"\n"), out.read_bytes().split(b"\n")
    assert a[0] == b[0] and b[0].startswith(b"Timecode,BlendshapeCount,") and len(a) == len(b)
    rot = slice(2 + 52, None)  # the rotations: not the model's, so the same text
    for ra, rb in zip(a[1:], b[1:]):
        assert ra.split(b",")[:2] == rb.split(b",")[:2] and ra.split(b",")[rot] == rb.split(b",")[rot]
        assert rb.endswith(b"\r") == ra.endswith(b"\r")
    assert all(a[1 + i] == b[1 + i] for i in range(50, 80))  # lost rows exactly as they came in
    back = read_clip(out)
    assert lost_spans(back.extras[LOST_KEY]) == [(50, 80)]
    assert main(["transfer", str(src), "--model", str(onnx_path), "--style", "emotion=happy,actor=A",
                 "--lost", "error", "-o", str(tmp_path / "no.csv")]) == 1
