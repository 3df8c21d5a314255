"""`facts export-phoneme-model`: a tiny Hugging Face Wav2Vec2ForCTC folder to ONNX."""

from __future__ import annotations

import json
import sys

import numpy as np
import onnx
import pytest
from phoneme_model import build_hf_model, tiny_hf_folder, tiny_onnx_model

from facts.cli import main
from facts.phonemes.inventory import load_inventory
from facts.phonemes.recogniser import Recogniser


@pytest.fixture(scope="session")
def tiny_onnx(tmp_path_factory):
    return tiny_onnx_model(tmp_path_factory)


def test_export_has_the_contract_and_default_vocab(tiny_onnx):
    m = onnx.load(str(tiny_onnx))
    (inp,) = m.graph.input
    assert inp.name == "input_values"
    assert [d.dim_param or d.dim_value for d in inp.type.tensor_type.shape.dim] == ["batch", "samples"]
    (out,) = m.graph.output
    assert out.name == "logits"
    assert [d.dim_param or d.dim_value for d in out.type.tensor_type.shape.dim] == ["batch", "frames", 392]
    vocab = json.loads((tiny_onnx.parent / "vocab.json").read_text(encoding="utf-8"))
    assert [t for t, _ in sorted(vocab.items(), key=lambda kv: kv[1])] == list(load_inventory().tokens)
    assert not [p.name for p in tiny_onnx.parent.iterdir() if p.name.startswith(".")]  # no temporaries left


def test_onnx_matches_torch_at_a_third_length(tiny_onnx, tmp_path_factory):
    import torch
    import transformers

    hf = tiny_hf_folder(tmp_path_factory)
    model = transformers.Wav2Vec2ForCTC.from_pretrained(str(hf), local_files_only=True).eval()
    x = np.random.default_rng(5).standard_normal((2, 23456)).astype(np.float32)
    with torch.no_grad():
        ref = model(torch.from_numpy(x)).logits.numpy()
    got = Recogniser(tiny_onnx, threads=1).session.run(["logits"], {"input_values": x})[0]
    assert got.shape == ref.shape == (2, 73, 392)
    np.testing.assert_allclose(got, ref, atol=1e-4)


def test_folder_vocab_wins(tmp_path):
    hf = build_hf_model(tmp_path / "hf", vocab_size=6, hidden=16, layers=1, conv_dim=8)
    tokens = {"<pad>": 0, "<unk>": 1, "a": 2, "p": 3, "i": 4, "s": 5}
    (hf / "vocab.json").write_text(json.dumps(tokens), encoding="utf-8")
    out = tmp_path / "out" / "m.onnx"
    assert main(["export-phoneme-model", str(hf), "-o", str(out)]) == 0
    assert json.loads((out.parent / "vocab.json").read_text(encoding="utf-8")) == tokens
    assert Recogniser(out, threads=1).inventory.tokens == ("<pad>", "<unk>", "a", "p", "i", "s")


def test_refusals_write_nothing(tmp_path, capsys):
    hf = build_hf_model(tmp_path / "hf", vocab_size=6, hidden=16, layers=1, conv_dim=8)
    out = tmp_path / "out" / "m.onnx"
    # 6 outputs but no vocab.json in the folder: the 392-token default does not fit
    assert main(["export-phoneme-model", str(hf), "-o", str(out)]) == 1
    assert "has 6 outputs but the vocabulary" in capsys.readouterr().err
    assert main(["export-phoneme-model", str(tmp_path / "nothing"), "-o", str(out)]) == 1
    assert "no such folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["export-phoneme-model", str(tmp_path / "empty"), "-o", str(out)]) == 1
    assert "no config.json" in capsys.readouterr().err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_existing_output_needs_force(tiny_onnx, tmp_path_factory, capsys):
    hf = tiny_hf_folder(tmp_path_factory)
    assert main(["export-phoneme-model", str(hf), "-o", str(tiny_onnx)]) == 1
    assert "already exists (pass --force" in capsys.readouterr().err


def test_without_transformers_a_clear_message(tmp_path, monkeypatch, capsys):
    (tmp_path / "config.json").write_text("{}", encoding="utf-8")
    monkeypatch.setitem(sys.modules, "transformers", None)
    assert main(["export-phoneme-model", str(tmp_path), "-o", str(tmp_path / "m.onnx")]) == 1
    err = capsys.readouterr().err
    assert "needs the optional package 'transformers'" in err and "facts[export]" in err
    assert not (tmp_path / "m.onnx").exists()
