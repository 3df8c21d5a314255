"""Versioned checkpoints: round trip, rebuilding, refusals (unknown version, other controls), describe."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from facts.toolkit.errors import FactsError, FormatError, SchemaVersionError
from facts.train.checkpoint import (
    DataInfo,
    build_model,
    check_controls,
    describe,
    load_checkpoint,
    read_header,
    save_checkpoint,
)
from facts.train.networks import (
    Discriminator,
    Generator,
    GeneratorOptions,
    NetSpec,
    VisemeClassifier,
    VisemeReader,
    build_network,
)

CONTROLS = ("jawOpen", "mouthClose", "browInnerUp")


def info() -> DataInfo:
    return DataInfo(
        controls=CONTROLS, rig="arkit", fps=60.0, style_axes=(("emotion", ("happy", "sad")),),
        mean=np.array([0.1, 0.2, 1 / 3], np.float32), std=np.array([1.5, 0.7, 0.3], np.float32),
        minimum=np.zeros(3, np.float32), maximum=np.array([1.0, 0.9, 0.8], np.float32), fingerprint="ab" * 32,
    )


def spec(kind: str) -> NetSpec:
    return NetSpec(kind=kind, n_controls=3, axis_sizes=(2,), hidden=8, enc_blocks=1, dec_blocks=0)


@pytest.fixture
def gan_ckpt(tmp_path):
    torch.manual_seed(0)
    parts = {"generator": Generator(spec("generator")), "discriminator": Discriminator(spec("discriminator"))}
    path = save_checkpoint(tmp_path / "g.safetensors", "stargan", parts, info(), {"steps": 7}, 7, {"score": 0.5})
    return path, parts


def test_round_trip(gan_ckpt):
    path, parts = gan_ckpt
    ckpt = load_checkpoint(path)
    assert ckpt.kind == "stargan" and ckpt.step == 7 and ckpt.metrics == {"score": 0.5}
    assert ckpt.config == {"steps": 7}
    assert ckpt.specs["generator"] == parts["generator"].spec
    d = ckpt.data
    assert d.controls == CONTROLS and d.rig == "arkit" and d.style_axes == (("emotion", ("happy", "sad")),)
    for got, want in ((d.mean, info().mean), (d.std, info().std), (d.maximum, info().maximum)):
        assert got.dtype == np.float32 and np.array_equal(got, want)  # bit-exact through JSON
    h = ckpt.header
    assert h["schema"] == "facts.checkpoint" and h["version"] == 2
    assert h["data"]["visemes"][0] == "sil" and len(h["data"]["visemes"]) == 16
    assert h["facts_version"]


def test_build_model_reproduces_outputs(gan_ckpt):
    path, parts = gan_ckpt
    ckpt = load_checkpoint(path)
    g = build_model(ckpt)
    assert ckpt.default_part() == "generator" and not g.training
    x, code = torch.randn(2, 11, 3), torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    want, _ = parts["generator"].eval()(x, code)
    got, _ = g(x, code)
    torch.testing.assert_close(got, want, rtol=0, atol=0)
    assert isinstance(build_model(ckpt, "discriminator"), Discriminator)
    with pytest.raises(FactsError, match="no part 'viseme'"):
        build_model(ckpt, "viseme")


def _rewrite_header(path, out, change):
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        header = json.loads(f.metadata()["facts"])
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    change(header)
    save_file(tensors, str(out), metadata={"facts": json.dumps(header)})
    return out


def test_refuses_unknown_version(gan_ckpt, tmp_path):
    path, _ = gan_ckpt
    newer = _rewrite_header(path, tmp_path / "v9.safetensors", lambda h: h.update(version=9))
    with pytest.raises(SchemaVersionError, match="version 9"):
        load_checkpoint(newer)
    with pytest.raises(SchemaVersionError):
        describe(newer)


def test_refuses_foreign_and_damaged_files(tmp_path):
    plain = tmp_path / "plain.safetensors"
    save_file({"w": torch.zeros(2)}, str(plain))
    with pytest.raises(FormatError, match="without a facts checkpoint header"):
        load_checkpoint(plain)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a safetensors file at all")
    with pytest.raises(FormatError, match="not a safetensors checkpoint"):
        read_header(junk)
    # facts info says what is wrong with a .safetensors, rather than calling it "not a clip format".
    with pytest.raises(FormatError, match="without a facts checkpoint header"):
        describe(plain)
    with pytest.raises(FormatError, match="not a safetensors checkpoint"):
        describe(junk)
    with pytest.raises(FactsError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.safetensors")


def test_weights_that_do_not_fit_are_refused(gan_ckpt, tmp_path):
    path, _ = gan_ckpt

    def widen(h):
        h["parts"]["generator"]["hidden"] = 16

    bad = _rewrite_header(path, tmp_path / "bad.safetensors", widen)
    with pytest.raises(FormatError, match="do not fit"):
        build_model(load_checkpoint(bad))


REST = -0.1 / 1.5  # jawOpen's raw 0, normalised


def _v1(kind: str, **extra) -> dict:
    """A part's spec as a version 1 header held it: the options in ``extra``."""
    return {"kind": kind, "n_controls": 3, "axis_sizes": [2] if kind != "viseme" else [], "hidden": 8,
            "enc_blocks": 1, "dec_blocks": 0, "dropout": 0.4, "leaky_slope": 0.2, "n_visemes": 16, "extra": extra}


V1_READER = _v1("viseme", lookahead=1)
V1_GENERATOR = _v1("generator", style_to_output=True, style_scale=True, style_combos=True, source_detach=True,
                   source_pool="sequence", zero_out=True, affine_columns=[0], affine_rest=[REST],
                   viseme_path={"reader": V1_READER, "context": 1, "index": [0, 1, 2], "scale": [1.0, 0.5, 2.0],
                                "shift": [0.0, 0.1, -0.1], "columns": [1], "hidden": 4})
# The same generator in version 2: every option under its config key's name.
READER = NetSpec(kind="viseme", n_controls=3, hidden=8, enc_blocks=1, dec_blocks=0, viseme_lookahead=1)
GENERATOR = NetSpec(kind="generator", n_controls=3, axis_sizes=(2,), hidden=8, enc_blocks=1, dec_blocks=0,
                    generator=GeneratorOptions(
                        style_to_output=True, style_scale=True, style_combos=True, source_detach=True,
                        source_pool="sequence", zero_out=True, affine_group=(0,), affine_pivot=(REST,),
                        viseme_path=VisemeReader(spec=READER, index=(0, 1, 2), scale=(1.0, 0.5, 2.0),
                                                 shift=(0.0, 0.1, -0.1), columns=(1,)),
                        viseme_context=1, viseme_map_hidden=4))


def _as_v1(path, out, parts: dict) -> object:
    """``path`` rewritten as a version 1 checkpoint whose parts are ``parts`` (v1 spec dicts)."""
    return _rewrite_header(path, out, lambda h: h.update(version=1, parts=parts))


def test_options_round_trip_through_the_header(tmp_path):
    assert NetSpec.from_json(json.loads(json.dumps(GENERATOR.to_json()))) == GENERATOR
    assert set(GENERATOR.to_json()["generator"]) == {f for f in GeneratorOptions.__dataclass_fields__}
    assert "generator" not in READER.to_json() and READER.to_json()["viseme_lookahead"] == 1
    torch.manual_seed(0)
    parts = {"generator": build_network(GENERATOR)}
    path = save_checkpoint(tmp_path / "g.safetensors", "stargan", parts, info(), {}, 1)
    assert load_checkpoint(path).specs["generator"] == GENERATOR
    with pytest.raises(ValueError, match="has no generator options"):
        NetSpec(kind="discriminator", n_controls=3, generator=GeneratorOptions(zero_out=True))


def test_a_version_1_checkpoint_loads_with_its_extra_options_typed(tmp_path):
    torch.manual_seed(0)
    g, d = build_network(GENERATOR), build_network(spec("discriminator"))
    with torch.no_grad():
        for p in g.parameters():
            p.normal_(0.0, 0.3)
    path = save_checkpoint(tmp_path / "g.safetensors", "stargan", {"generator": g, "discriminator": d}, info(), {}, 3)
    old = _as_v1(path, tmp_path / "v1.safetensors", {"generator": V1_GENERATOR, "discriminator": _v1("discriminator")})
    ckpt = load_checkpoint(old)
    assert ckpt.header["version"] == 1
    assert ckpt.specs == {"generator": GENERATOR, "discriminator": spec("discriminator")}
    x, code = torch.randn(2, 11, 3), torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    with torch.no_grad():
        torch.testing.assert_close(build_model(ckpt)(x, code)[0], g.eval()(x, code)[0], rtol=0, atol=0)
    assert any("viseme path: a frozen V (hidden 8)" in line and "MLP correction of width 4" in line
               for line in describe(old))
    v = save_checkpoint(tmp_path / "v.safetensors", "viseme", {"viseme": build_network(READER)}, info(), {}, 1)
    assert load_checkpoint(_as_v1(v, tmp_path / "v1v.safetensors", {"viseme": V1_READER})).specs["viseme"] == READER


@pytest.mark.parametrize("part, key", [
    (_v1("generator", code_after_gru=True), "net.code_after_gru"),
    (_v1("viseme", input_gain=[1.0, 1.0, 0.0]), "net.viseme_other_gain"),
])
def test_a_version_1_network_trained_with_a_removed_option_is_one_line_naming_it(tmp_path, part, key):
    v = save_checkpoint(tmp_path / "v.safetensors", "viseme", {"viseme": VisemeClassifier(spec("viseme"))}, info(),
                        {}, 1)
    old = _as_v1(v, tmp_path / "old.safetensors", {"viseme": part})
    for read in (load_checkpoint, describe):
        with pytest.raises(FactsError, match=rf"old.safetensors: this \w+ network was trained with {key}, which was "
                                             "removed .*train it again without it") as e:
            read(old)
        assert "\n" not in str(e.value)


def test_a_version_1_removed_option_held_off_loads(gan_ckpt, tmp_path):
    path, parts = gan_ckpt
    off = _as_v1(path, tmp_path / "off.safetensors", {"generator": _v1("generator", code_after_gru=False),
                                                      "discriminator": _v1("discriminator")})
    assert load_checkpoint(off).specs["generator"] == parts["generator"].spec


def test_check_controls_names_the_difference(tmp_path):
    path = save_checkpoint(tmp_path / "v.safetensors", "viseme", {"viseme": VisemeClassifier(spec("viseme"))},
                           info(), {}, 1)
    ckpt = load_checkpoint(path)
    check_controls(ckpt, CONTROLS, "dataset d")
    with pytest.raises(FactsError, match="missing from dataset d: browInnerUp; not in the checkpoint: eyeBlinkLeft"):
        check_controls(ckpt, ("jawOpen", "mouthClose", "eyeBlinkLeft"), "dataset d")
    with pytest.raises(FactsError, match="another order \\(column 0: 'jawOpen' vs 'mouthClose'\\)"):
        check_controls(ckpt, ("mouthClose", "jawOpen", "browInnerUp"), "dataset d")


def test_describe_lines(gan_ckpt):
    path, _ = gan_ckpt
    lines = describe(path)
    assert lines is not None
    text = "\n".join(lines)
    assert "kind stargan, step 7" in text and "3 controls at 60.0 fps" in text
    assert "style axis emotion: happy, sad" in text and "part generator: generator network, hidden 8" in text
    assert "score 0.5" in text
