"""Tiny random-weight wav2vec2 CTC recognisers for tests, built once per test session.

The real model's front end (conv kernels (10,3,3,3,3,2,2), strides (5,2,2,2,2,2,2), layer
norm, 392 outputs) with tiny hidden sizes, saved with ``save_pretrained`` and exported with
``facts export-phoneme-model``. Use from a test module::

    from phoneme_model import tiny_onnx_model

    @pytest.fixture(scope="session")
    def tiny_onnx(tmp_path_factory):
        return tiny_onnx_model(tmp_path_factory)
"""

from __future__ import annotations

from pathlib import Path

import pytest

_CACHE: dict[str, Path] = {}


def build_hf_model(folder: Path, vocab_size: int = 392, seed: int = 0, hidden: int = 32, layers: int = 2,
                   heads: int = 2, intermediate: int = 64, conv_dim: int = 16) -> Path:
    """Save a random-weight ``Wav2Vec2ForCTC`` with the real conv front end into ``folder``."""
    import torch
    import transformers

    torch.manual_seed(seed)
    config = transformers.Wav2Vec2Config(
        vocab_size=vocab_size,
        hidden_size=hidden,
        num_hidden_layers=layers,
        num_attention_heads=heads,
        intermediate_size=intermediate,
        conv_dim=(conv_dim,) * 7,
        conv_kernel=(10, 3, 3, 3, 3, 2, 2),
        conv_stride=(5, 2, 2, 2, 2, 2, 2),
        conv_bias=True,
        feat_extract_norm="layer",
        do_stable_layer_norm=True,
        num_conv_pos_embeddings=16,
        num_conv_pos_embedding_groups=4,
        pad_token_id=0,
        bos_token_id=1,
        eos_token_id=2,
    )
    model = transformers.Wav2Vec2ForCTC(config).eval()
    model.save_pretrained(str(folder))
    return folder


def tiny_onnx_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The exported tiny model (``phonemes.onnx`` with ``vocab.json`` beside it), built once."""
    if "onnx" not in _CACHE:
        from facts.cli import main

        root = tmp_path_factory.mktemp("phoneme_model")
        hf = build_hf_model(root / "hf")
        out = root / "onnx" / "phonemes.onnx"
        assert main(["export-phoneme-model", str(hf), "-o", str(out)]) == 0
        _CACHE["hf"] = hf
        _CACHE["onnx"] = out
    return _CACHE["onnx"]


def tiny_hf_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The Hugging Face folder the tiny ONNX model was exported from."""
    tiny_onnx_model(tmp_path_factory)
    return _CACHE["hf"]
