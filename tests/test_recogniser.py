"""The ONNX recogniser on a tiny random-weight wav2vec2 export: contract, chunking, edge cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from phoneme_model import tiny_onnx_model

from facts.phonemes.aligned import LOG_FLOOR
from facts.phonemes.frame_align import n_recogniser_frames
from facts.phonemes.recogniser import EPS, INPUT, OUTPUT, Recogniser, chunk_plan
from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.resample import resample_audio


@pytest.fixture(scope="session")
def tiny_onnx(tmp_path_factory):
    return tiny_onnx_model(tmp_path_factory)


def speechlike(seconds: float, seed: int = 0) -> np.ndarray:
    """Noise whose loudness changes a lot, so per-chunk normalisation would show."""
    rng = np.random.default_rng(seed)
    n = int(seconds * 16000)
    env = np.where(np.arange(n) < n // 2, 0.01, 0.5) * (1 + 0.5 * np.sin(np.arange(n) / 800))
    return (rng.standard_normal(n) * env).astype(np.float32)


def direct(rec: Recogniser, x: np.ndarray) -> np.ndarray:
    """The model run by hand on the whole utterance (reference for the toolkit's path)."""
    xd = x.astype(np.float64)
    z = ((xd - xd.mean()) / np.sqrt(xd.var() + EPS)).astype(np.float32)[None]
    logits = rec.session.run([OUTPUT], {INPUT: z})[0][0].astype(np.float64)
    top = logits.max(1, keepdims=True)
    return logits - np.log(np.exp(logits - top).sum(1, keepdims=True)) - top


def test_loads_and_matches_contract(tiny_onnx):
    rec = Recogniser(tiny_onnx, threads=1)
    assert len(rec.inventory) == 392 and rec.inventory.blank == 0
    assert rec.providers[-1] == "CPUExecutionProvider"
    lp = rec.log_probs(speechlike(1.0))
    assert lp.shape == (49, 392) and lp.dtype == np.float32
    np.testing.assert_allclose(np.log(np.exp(lp.astype(np.float64)).sum(axis=1)), 0.0, atol=1e-5)


def test_unchunked_equals_hand_run(tiny_onnx):
    x = speechlike(3.0)
    rec = Recogniser(tiny_onnx, threads=1, chunk_s=100.0)
    np.testing.assert_allclose(rec.log_probs(x), direct(rec, x), atol=1e-4)


def test_chunked_matches_unchunked(tiny_onnx):
    x = speechlike(6.3, seed=1)
    whole = Recogniser(tiny_onnx, threads=1, chunk_s=100.0).log_probs(x)
    # context covering the whole utterance: every chunk sees all of it, so results agree exactly
    full_ctx = Recogniser(tiny_onnx, threads=1, chunk_s=1.0, context_s=7.0)
    assert len(full_ctx.plan(len(x))) == 7
    np.testing.assert_allclose(full_ctx.log_probs(x), whole, atol=1e-4)
    # realistic context: within a small tolerance, and the same best token almost everywhere
    chunked = Recogniser(tiny_onnx, threads=1, chunk_s=1.0, context_s=0.5).log_probs(x)
    assert chunked.shape == whole.shape
    assert np.abs(chunked - whole).max() < 0.02
    assert (chunked.argmax(1) == whole.argmax(1)).mean() > 0.98
    # without context the chunk edges are visibly worse: the context is doing the work
    bare = Recogniser(tiny_onnx, threads=1, chunk_s=1.0, context_s=0.0).log_probs(x)
    assert np.abs(bare - whole).max() > 5 * np.abs(chunked - whole).max()


@settings(max_examples=60, deadline=None)
@given(st.integers(400, 200_000), st.integers(1, 300), st.integers(0, 80))
def test_chunk_plan_tiles_frames_on_320_sample_boundaries(n, chunk, context):
    plan = chunk_plan(n, chunk, context)
    frames = n_recogniser_frames(n)
    covered = 0
    for c in plan:
        assert c.start % 320 == 0 and 0 <= c.start < c.stop <= n
        assert c.frame_from == covered
        # the chunk's input yields exactly the frames it keeps plus its context
        assert n_recogniser_frames(c.stop - c.start) >= c.keep_to
        assert c.frame_from - c.keep_from == c.start // 320
        covered += c.keep_to - c.keep_from
    assert covered == frames


def test_short_silent_and_resampled_audio(tiny_onnx):
    rec = Recogniser(tiny_onnx, threads=1)
    assert rec.log_probs(np.ones(399, np.float32)).shape == (0, 392)
    assert rec.log_probs(speechlike(0.025)).shape == (1, 392)
    silent = rec.log_probs(np.zeros(16000, np.float32))
    assert silent.shape == (49, 392)
    assert (silent[:, 0] == 0).all() and (silent[:, 1:] == LOG_FLOOR).all()
    x8 = speechlike(2.0)[::2].copy()
    lp8 = rec.log_probs(x8, rate=8000)
    assert lp8.shape == (n_recogniser_frames(2 * len(x8)), 392)
    np.testing.assert_allclose(lp8, rec.log_probs(resample_audio(x8, 8000, 16000)), atol=1e-6)


def test_bad_audio(tiny_onnx):
    rec = Recogniser(tiny_onnx, threads=1)
    with pytest.raises(FormatError, match="empty"):
        rec.log_probs(np.zeros(0, np.float32))
    x = speechlike(1.0)
    x[8000] = np.nan
    with pytest.raises(FormatError, match="sample 8000 .* is NaN"):
        rec.log_probs(x, source="take.wav")
    with pytest.raises(FormatError, match="mono"):
        rec.log_probs(np.zeros((100, 2), np.float32))


def test_provider_and_option_errors(tiny_onnx, tmp_path):
    import onnxruntime as ort

    if "CUDAExecutionProvider" not in ort.get_available_providers():
        with pytest.raises(FactsError, match="no CUDAExecutionProvider"):
            Recogniser(tiny_onnx, provider="cuda")
    with pytest.raises(FactsError, match="unknown execution provider"):
        Recogniser(tiny_onnx, provider="tpu")
    with pytest.raises(FactsError, match="chunk length"):
        Recogniser(tiny_onnx, chunk_s=0)
    with pytest.raises(FactsError, match="no such model"):
        Recogniser(tmp_path / "none.onnx")
