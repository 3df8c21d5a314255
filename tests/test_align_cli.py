"""`facts align` on the ONNX path: single takes, batch over a manifest, and bad input."""

from __future__ import annotations

import shutil
import struct

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper
from phoneme_model import tiny_onnx_model

from facts.cli import main
from facts.phonemes.aligned import read_aligned
from facts.toolkit.clip import Clip
from facts.toolkit.formats import write_clip
from facts.toolkit.wav import write_wav


@pytest.fixture(scope="session")
def tiny_onnx(tmp_path_factory):
    return tiny_onnx_model(tmp_path_factory)


def noise(seconds: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (0.1 * rng.standard_normal(int(seconds * 16000))).astype(np.float32)


def take(folder, name: str, seconds: float, frames: int, fps: float = 30.0, seed: int = 0):
    """A WAV of ``seconds`` and a CSV animation of ``frames`` frames."""
    folder.mkdir(parents=True, exist_ok=True)
    wav = write_wav(folder / f"{name}.wav", noise(seconds, seed), 16000)
    values = np.random.default_rng(seed).random((frames, 2)).astype(np.float32)
    csv = write_clip(Clip(values, ("jawOpen", "mouthClose"), fps), folder / f"{name}.csv")
    return wav, csv


def float_wav(path, samples: np.ndarray, rate: int = 16000):
    """A float32 WAV written byte by byte (the toolkit's writer refuses NaN)."""
    data = samples.astype("<f4").tobytes()
    fmt = struct.pack("<HHIIHH", 3, 1, rate, rate * 4, 4, 32)
    path.write_bytes(b"RIFF" + struct.pack("<I", 4 + 8 + len(fmt) + 8 + len(data)) + b"WAVE"
                     + b"fmt " + struct.pack("<I", len(fmt)) + fmt + b"data" + struct.pack("<I", len(data)) + data)
    return path


def test_real_sample_end_to_end(tiny_onnx, samples, tmp_path):
    wav = samples / "facegood" / "1114_2_01.wav"
    csv = samples / "facegood" / "facegood_1114_2_01.csv"
    out = tmp_path / "take.aligned.npz"
    assert main(["align", str(wav), str(csv), "--model", str(tiny_onnx), "-o", str(out), "--threads", "1"]) == 0
    t = read_aligned(out)
    assert t.n_frames == 3295 and t.fps == 30.0 and t.phone_source == "onnx"
    assert t.phoneme_logprobs.shape == (3295, 392) and t.viseme_probs.shape == (3295, 16)
    np.testing.assert_allclose(t.frame_times, np.arange(3295) / 30.0)
    np.testing.assert_allclose(np.exp(t.phoneme_logprobs.astype(np.float64)).sum(1), 1.0, atol=1e-4)
    p = t.provenance
    assert p["phone_source"] == "onnx" and len(p["source"]["model_sha256"]) == 64
    assert set(p["inputs"]) == {"audio", "animation"} and p["source"]["posterior"]["policy"] == "hold"


def test_offset_pads_with_silence_and_warns(tiny_onnx, tmp_path, capsys):
    wav, csv = take(tmp_path, "a", 2.0, 75)  # 2 s of audio, 2.5 s of animation
    late = tmp_path / "late.npz"
    assert main(["align", str(wav), str(csv), "--model", str(tiny_onnx), "-o", str(late), "--offset", "0.5"]) == 0
    assert "audio ends 0.000 s" not in capsys.readouterr().err
    # the same as aligning audio that has the half second of silence in it already
    padded = write_wav(tmp_path / "padded.wav", np.concatenate([np.zeros(8000, np.float32), noise(2.0)]), 16000)
    ref = tmp_path / "ref.npz"
    assert main(["align", str(padded), str(csv), "--model", str(tiny_onnx), "-o", str(ref)]) == 0
    np.testing.assert_allclose(read_aligned(late).phoneme_logprobs, read_aligned(ref).phoneme_logprobs, atol=1e-4)
    # without the offset the audio is 0.5 s short of the animation: a warning, still aligned
    short = tmp_path / "short.npz"
    assert main(["align", str(wav), str(csv), "--model", str(tiny_onnx), "-o", str(short)]) == 0
    assert "audio ends 0.500 s before the animation" in capsys.readouterr().err
    assert read_aligned(short).n_frames == 75


def test_animation_shorter_than_one_recogniser_window_is_sil(tiny_onnx, tmp_path):
    wav, _ = take(tmp_path, "a", 1.0, 10)
    one = write_clip(Clip(np.zeros((1, 1), np.float32), ("jawOpen",), 60.0), tmp_path / "one.csv")
    out = read_aligned(_align(tiny_onnx, wav, one, tmp_path / "one.npz", "--fps", "60"))
    assert out.n_frames == 1 and out.viseme_ids().tolist() == [0]
    assert out.phoneme_logprobs[0, 0] == 0.0  # certain blank


def test_policy_choice_changes_visemes_not_phonemes(tiny_onnx, tmp_path):
    wav, csv = take(tmp_path, "a", 2.0, 60)
    outs = {}
    for policy in ("hold", "renorm"):
        outs[policy] = read_aligned(_align(tiny_onnx, wav, csv, tmp_path / f"{policy}.npz", "--policy", policy))
    np.testing.assert_array_equal(outs["hold"].phoneme_logprobs, outs["renorm"].phoneme_logprobs)
    assert outs["hold"].provenance["source"]["posterior"]["policy"] == "hold"
    assert outs["renorm"].provenance["source"]["posterior"]["policy"] == "renorm"


def _align(model, wav, csv, out, *extra):
    assert main(["align", str(wav), str(csv), "--model", str(model), "-o", str(out), *extra]) == 0
    return out


def _manifest(tmp_path, n: int = 3):
    lines = ["take,animation,audio,aligned,emotion"]
    for i in range(n):
        take(tmp_path / "data", f"t{i}", 1.0 + 0.2 * i, 30 + 6 * i, seed=i)
        lines.append(f"t{i},data/t{i}.csv,data/t{i}.wav,aligned/t{i}.npz,neutral")
    path = tmp_path / "takes.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def test_batch_skips_up_to_date_takes(tiny_onnx, tmp_path, capsys):
    manifest = _manifest(tmp_path)
    args = ["align", "--manifest", str(manifest), "--model", str(tiny_onnx), "--workers", "2"]
    assert main(args) == 0
    assert "aligned 3 takes, 0 already up to date, 0 failed" in capsys.readouterr().out
    frames = [read_aligned(tmp_path / "aligned" / f"t{i}.npz").n_frames for i in range(3)]
    assert frames == [30, 36, 42]
    stamp = (tmp_path / "aligned" / "t1.npz").stat().st_mtime_ns
    assert main(args) == 0
    assert "aligned 0 takes, 3 already up to date" in capsys.readouterr().out
    assert (tmp_path / "aligned" / "t1.npz").stat().st_mtime_ns == stamp
    # another option is other work; so is a changed input
    assert main(args + ["--hold", "0.1"]) == 0
    assert "aligned 3 takes" in capsys.readouterr().out
    write_wav(tmp_path / "data" / "t2.wav", noise(1.4, seed=9), 16000)
    assert main(args + ["--hold", "0.1"]) == 0
    assert "aligned 1 takes, 2 already up to date" in capsys.readouterr().out
    assert main(args + ["--hold", "0.1", "--force"]) == 0
    assert "aligned 3 takes" in capsys.readouterr().out


def test_batch_shards(tiny_onnx, tmp_path, capsys):
    manifest = _manifest(tmp_path)
    assert main(["align", "--manifest", str(manifest), "--model", str(tiny_onnx), "--shard", "2/2"]) == 0
    assert sorted(p.name for p in (tmp_path / "aligned").iterdir()) == ["t1.npz"]
    assert main(["align", "--manifest", str(manifest), "--model", str(tiny_onnx), "--shard", "0/2"]) == 1
    assert "K must be between 1 and N" in capsys.readouterr().err


def test_batch_collects_failures(tiny_onnx, tmp_path, capsys):
    manifest = _manifest(tmp_path)
    (tmp_path / "data" / "t0.wav").unlink()
    assert main(["align", "--manifest", str(manifest), "--model", str(tiny_onnx)]) == 1
    captured = capsys.readouterr()
    assert "aligned 2 takes, 0 already up to date, 1 failed" in captured.out
    assert "t0:" in captured.err and "no such audio file" in captured.err
    assert not (tmp_path / "aligned" / "t0.npz").exists()


def _graph_model(path, input_name: str, input_shape: list, output_name: str = "logits"):
    inp = helper.make_tensor_value_info(input_name, TensorProto.FLOAT, input_shape)
    out = helper.make_tensor_value_info(output_name, TensorProto.FLOAT, None)
    graph = helper.make_graph([helper.make_node("Identity", [input_name], [output_name])], "g", [inp], [out])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    return path


def _bad_cases(tiny_onnx, tmp_path):
    wav, csv = take(tmp_path, "ok", 1.0, 30)
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"this is not an onnx model")
    mismatch = tmp_path / "mismatch" / "phonemes.onnx"
    mismatch.parent.mkdir()
    shutil.copy(tiny_onnx, mismatch)
    (mismatch.parent / "vocab.json").write_text('{"<pad>": 0, "a": 1, "b": 2}', encoding="utf-8")
    empty = write_wav(tmp_path / "empty.wav", np.zeros(0, np.float32), 16000)
    nan = noise(1.0)
    nan[1234] = np.nan
    nan_wav = float_wav(tmp_path / "nan.wav", nan)
    no_frames = tmp_path / "noframes.csv"
    no_frames.write_text("time,jawOpen\n", encoding="utf-8")
    m = str(tiny_onnx)
    return {
        "missing model": ([str(wav), str(csv), "--model", str(tmp_path / "nope.onnx")], "no such model file"),
        "unreadable model": ([str(wav), str(csv), "--model", str(garbage)], "not a loadable ONNX model"),
        "wrong input name": ([str(wav), str(csv), "--model",
                              str(_graph_model(tmp_path / "name.onnx", "audio", ["b", "n"]))],
                             "needs exactly ['input_values']"),
        "wrong rank": ([str(wav), str(csv), "--model",
                        str(_graph_model(tmp_path / "rank.onnx", "input_values", ["b", "n", 1]))],
                       "rank 3, expected float32 [batch, samples]"),
        "vocabulary mismatch": ([str(wav), str(csv), "--model", str(mismatch)],
                                "gives 392 logits per frame but the vocabulary"),
        "empty audio": ([str(empty), str(csv), "--model", m], "the audio is empty"),
        "NaN in audio": ([str(nan_wav), str(csv), "--model", m], "frame 1234: NaN"),  # the WAV reader names the sample
        "animation without frames": ([str(wav), str(no_frames), "--model", m], "zero frames"),
        "no phone source": ([str(wav), str(csv)], "choose a phone source"),
    }


@pytest.mark.parametrize("case", ["missing model", "unreadable model", "wrong input name", "wrong rank",
                                  "vocabulary mismatch", "empty audio", "NaN in audio", "animation without frames",
                                  "no phone source"])
def test_bad_input_one_line_nonzero_nothing_written(tiny_onnx, tmp_path, capsys, case):
    argv, message = _bad_cases(tiny_onnx, tmp_path)[case]
    out = tmp_path / "out" / "take.npz"
    assert main(["align", *argv, "-o", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert message in err, err
    assert len(err.splitlines()) == 1 and err.startswith("facts align: error: ")
    assert not (tmp_path / "out").exists()
