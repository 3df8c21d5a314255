"""``facts align`` end to end with the model-free phone sources: TextGrid and pocketsphinx.

Drives :func:`facts.cli.main` as a user would, then reads the aligned ``.npz`` back and
checks the visemes at the animation's frame times.
"""

from __future__ import annotations

import numpy as np
import pytest

from facts.cli import main
from facts.phonemes.aligned import read_aligned
from facts.phonemes.inventory import load_inventory
from facts.phonemes.phone_intervals import aligned_from_intervals, token_lookup
from facts.phonemes.sources.pocketsphinx_aligner import align_transcript
from facts.phonemes.sources.textgrid_source import ipa_token
from facts.phonemes.textgrid import Interval, TextGrid, write_textgrid
from facts.phonemes.viseme_map import token_visemes
from facts.phonemes.visemes import VISEMES
from facts.toolkit.clip import Clip
from facts.toolkit.formats import write_clip
from facts.toolkit.manifest import write_manifest
from facts.toolkit.wav import read_audio, write_wav

FPS = 30.0
# "my father's face": each phone with the viseme Polly's table gives it, written by hand so
# the test does not reuse the code's own map.
PHONES = [
    ("", 0.0, 0.1, "sil"), ("M", 0.1, 0.2, "p"), ("AY1", 0.2, 0.35, "a"), ("sp", 0.35, 0.4, "sil"),
    ("F", 0.4, 0.5, "f"), ("AA1", 0.5, 0.65, "a"), ("DH", 0.65, 0.7, "T"), ("ER0", 0.7, 0.8, "@"),
    ("Z", 0.8, 0.85, "s"), ("F", 0.85, 0.95, "f"), ("EY1", 0.95, 1.1, "e"), ("S", 1.1, 1.25, "s"),
    ("sil", 1.25, 1.5, "sil"),
]


def _clip(path, seconds: float) -> None:
    n = int(np.ceil(seconds * FPS))
    rng = np.random.default_rng(0)
    values = rng.uniform(0, 1, size=(n, 3)).astype(np.float32)
    write_clip(Clip(values, ("jawOpen", "mouthClose", "mouthFunnel"), FPS), path)


def _expected_visemes(n: int, shift: float = 0.0) -> list[str]:
    out = []
    for i in range(n):
        t = i / FPS
        hit = [v for _, a, b, v in PHONES if a + shift <= t + 1e-9 < b + shift]
        out.append(hit[0] if hit else "sil")
    return out


def _textgrid(path, short: bool, encoding: str):
    tiers = {
        "words": [Interval(0.1, 0.35, "my"), Interval(0.4, 0.85, "father's"), Interval(0.85, 1.25, "face")],
        "phones": [Interval(a, b, lab) for lab, a, b, _ in PHONES],
    }
    return write_textgrid(path, TextGrid(0.0, 1.5, tiers), short=short, encoding=encoding)


@pytest.mark.parametrize(("short", "encoding"), [(False, "utf-8"), (True, "utf-16")])
def test_textgrid_round_trip(tmp_path, capsys, short, encoding):
    anim, out = tmp_path / "take.csv", tmp_path / "take.aligned.npz"
    _clip(anim, 1.5)
    tg = _textgrid(tmp_path / "take.TextGrid", short, encoding)
    assert main(["align", str(anim), "--textgrid", str(tg), "-o", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    take = read_aligned(out)
    assert take.phone_source == "textgrid" and take.n_frames == 45
    assert np.allclose(take.frame_times, np.arange(45) / FPS)
    assert [VISEMES[v] for v in take.viseme_ids()] == _expected_visemes(45)
    inv = load_inventory()
    assert take.phoneme_logprobs[0].argmax() == inv.blank
    assert take.phoneme_logprobs[4].argmax() == inv.index("m")


def test_textgrid_with_audio_and_offset(tmp_path):
    anim, out, wav = tmp_path / "take.csv", tmp_path / "o.npz", tmp_path / "take.wav"
    _clip(anim, 1.5)
    write_wav(wav, np.zeros(16000, np.float32), 16000)
    tg = _textgrid(tmp_path / "take.TextGrid", False, "utf-8")
    argv = ["align", str(wav), str(anim), "--textgrid", str(tg), "--offset", "0.2", "-o", str(out)]
    assert main(argv) == 0
    assert [VISEMES[v] for v in read_aligned(out).viseme_ids()] == _expected_visemes(45, shift=0.2)


def test_textgrid_errors_reach_the_user(tmp_path, capsys):
    anim = tmp_path / "take.csv"
    _clip(anim, 1.5)
    tg = _textgrid(tmp_path / "take.TextGrid", False, "utf-8")
    assert main(["align", str(anim), "--textgrid", str(tg), "--tier", "phonemes", "-o", str(tmp_path / "o.npz")]) == 1
    err = capsys.readouterr().err
    assert "no interval tier 'phonemes' (interval tiers: 'words', 'phones')" in err
    assert not (tmp_path / "o.npz").exists()


def test_textgrid_of_another_length_is_reported(tmp_path, capsys):
    anim = tmp_path / "take.csv"
    _clip(anim, 4.0)
    tg = _textgrid(tmp_path / "take.TextGrid", False, "utf-8")
    assert main(["align", str(anim), "--textgrid", str(tg), "-o", str(tmp_path / "o.npz")]) == 0
    assert "ends 2.500 s before the animation" in capsys.readouterr().err
    _clip(anim, 1.5)
    assert main(["align", str(anim), "--textgrid", str(tg), "-o", str(tmp_path / "o.npz")]) == 0
    assert "warning" not in capsys.readouterr().err
    assert main(["align", str(anim), "--textgrid", str(tg), "--offset", "nan", "-o", str(tmp_path / "o.npz")]) == 1
    assert "offset must be a finite number of seconds" in capsys.readouterr().err


# --- pocketsphinx ------------------------------------------------------------------------

TEXT = "Pack my box with five dozen jugs."


@pytest.fixture(scope="module")
def spoken(tmp_path_factory):
    pytest.importorskip("pocketsphinx")
    pytest.importorskip("espeakng_loader")
    from facts.synth.espeak import speak

    speech = speak(TEXT, voice="en-us")
    folder = tmp_path_factory.mktemp("spoken")
    wav, anim = folder / "take.wav", folder / "take.csv"
    write_wav(wav, speech.samples, speech.rate)
    _clip(anim, speech.samples.size / speech.rate)
    return speech, wav, anim


@pytest.fixture(scope="module")
def direct(spoken):
    """The same take aligned through the Python API, for the CLI's output to equal."""
    speech, wav, _ = spoken
    inv = load_inventory()
    intervals = align_transcript(read_audio(wav), TEXT, inv, {})
    n = int(np.ceil(speech.samples.size / speech.rate * FPS))
    return aligned_from_intervals(intervals, np.arange(n) / FPS, FPS, inv, "pocketsphinx", {})


def _same_frames(take, expected) -> bool:
    return np.array_equal(take.viseme_probs, expected.viseme_probs) and np.array_equal(
        take.phoneme_logprobs, expected.phoneme_logprobs
    )


def _agreement(speech, take) -> float:
    """Share of speech frames whose aligned viseme is espeak's phone's (vowels as one class)."""
    inv = load_inventory()
    vis, idx = token_visemes(inv.tokens), token_lookup(inv)

    def broad(v: str) -> str:
        return "V" if v in "iu@aeEO" else v

    hits = total = 0
    got = [VISEMES[v] for v in take.viseme_ids()]
    for i, t in enumerate(take.frame_times):
        ph = [p for p in speech.phones if p.start_s <= t < p.end_s]
        if not ph:
            continue
        total += 1
        hits += broad(VISEMES[vis[ipa_token(ph[0].ipa, idx)]]) == broad(got[i])
    return hits / total


def test_pocketsphinx_transcript(tmp_path, spoken, direct):
    speech, wav, anim = spoken
    out = tmp_path / "ps.npz"
    assert main(["align", str(wav), str(anim), "--aligner", "pocketsphinx", "--transcript", TEXT, "-o", str(out)]) == 0
    take = read_aligned(out)
    assert take.phone_source == "pocketsphinx"
    assert _same_frames(take, direct)
    # Sanity against espeak's own phones (accuracy proper is tested on onsets in
    # test_pocketsphinx_aligner): measured 73%; the same alignment 0.1 s late scores 27%.
    # Stops are where frames disagree: espeak starts them later than the model does.
    assert _agreement(speech, take) >= 0.65


def test_pocketsphinx_transcript_file_and_pronounce(tmp_path, spoken, direct, capsys):
    _, wav, anim = spoken
    script = tmp_path / "script.txt"
    script.write_text("Pack my bocks with five dozen jugs.\n", encoding="utf-8")
    out = tmp_path / "ps.npz"
    base = ["align", str(wav), str(anim), "--aligner", "pocketsphinx", "--transcript-file", str(script), "-o", str(out)]
    assert main(base) == 1
    assert "'bocks'" in capsys.readouterr().err and not out.exists()
    # "bocks" said as the dictionary says "box": the same phones, so the same alignment.
    assert main(base + ["--pronounce", 'bocks="B AA1 K S"']) == 0
    assert _same_frames(read_aligned(out), direct)


def test_batch_manifest_both_sources(tmp_path, spoken, direct, capsys):
    _, wav, anim = spoken
    anim_tg = tmp_path / "tg.csv"
    _clip(anim_tg, 1.5)
    _textgrid(tmp_path / "tg.TextGrid", False, "utf-8")
    (tmp_path / "take.wav").write_bytes(wav.read_bytes())
    (tmp_path / "take.csv").write_bytes(anim.read_bytes())
    manifest = write_manifest(tmp_path / "takes.csv", [
        {"take": "tg", "animation": "tg.csv", "textgrid": "tg.TextGrid", "aligned": "out/tg.npz"},
        {"take": "ps", "animation": "take.csv", "audio": "take.wav", "sentence": TEXT, "aligned": "out/ps.npz"},
    ])
    tg_only = write_manifest(tmp_path / "tg.csv.manifest.csv", [
        {"take": "tg", "animation": "tg.csv", "textgrid": "tg.TextGrid", "aligned": "out/tg.npz"},
    ])

    assert main(["align", "--manifest", str(tg_only), "--source", "textgrid"]) == 0
    assert "aligned 1 takes" in capsys.readouterr().out
    assert [VISEMES[v] for v in read_aligned(tmp_path / "out" / "tg.npz").viseme_ids()] == _expected_visemes(45)
    assert main(["align", "--manifest", str(tg_only), "--source", "textgrid"]) == 0
    assert "1 already up to date" in capsys.readouterr().out

    assert main(["align", "--manifest", str(manifest), "--source", "pocketsphinx"]) == 1
    captured = capsys.readouterr()
    assert "aligned 1 takes" in captured.out and "1 failed" in captured.out
    assert "tg" in captured.err and "needs audio" in captured.err
    take = read_aligned(tmp_path / "out" / "ps.npz")
    assert take.phone_source == "pocketsphinx" and _same_frames(take, direct)


def test_batch_without_aligned_column_needs_a_folder_and_fills_the_column(tmp_path, capsys):
    (tmp_path / "takes").mkdir()
    _clip(tmp_path / "takes" / "a.csv", 1.5)
    _textgrid(tmp_path / "takes" / "a.TextGrid", False, "utf-8")
    manifest = write_manifest(tmp_path / "takes" / "m.csv", [
        {"take": "a", "animation": "a.csv", "textgrid": "a.TextGrid", "split": "train", "emotion": "sad"},
    ])
    assert main(["align", "--manifest", str(manifest), "--source", "textgrid"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "1 of 1 takes have no 'aligned' path" in err and "line 3" in err

    out = tmp_path / "aligned"
    assert main(["align", "--manifest", str(manifest), "--source", "textgrid", "-o", str(out)]) == 0
    assert "m-aligned.csv" in capsys.readouterr().out
    from facts.toolkit.manifest import read_manifest

    filled = read_manifest(out / "m-aligned.csv").rows[0]
    assert filled.aligned == out / "a.aligned.npz"
    assert filled.animation.resolve() == (tmp_path / "takes" / "a.csv").resolve()
    assert filled.textgrid.resolve() == (tmp_path / "takes" / "a.TextGrid").resolve()
    assert (filled.split, filled.styles) == ("train", {"emotion": "sad"})
    assert [VISEMES[v] for v in read_aligned(filled.aligned).viseme_ids()] == _expected_visemes(45)
