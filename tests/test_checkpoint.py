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
from facts.train.networks import Discriminator, Generator, NetSpec, VisemeClassifier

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
    assert h["schema"] == "facts.checkpoint" and h["version"] == 1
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
