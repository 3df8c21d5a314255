"""Face videos with sound: ``facts preview -o x.mp4``, the layout, and audio/picture sync over a 60 s take.

The sync test builds a take whose jaw opens exactly at clicks in its audio, encodes it through
the CLI, decodes the MP4 with PyAV and measures when the clicks are heard and the mouth is
seen opening: they must agree to within one frame everywhere in the minute.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facts.cli import main
from facts.phonemes.aligned import AlignedTake, write_aligned
from facts.phonemes.visemes import BILABIAL, N_VISEMES, VISEMES
from facts.render.face_video import VISEME_WORDS, VisemeTrack, bar_height, compose, time_code
from facts.render.video import audio_span
from facts.toolkit.clip import Clip
from facts.toolkit.formats import write_clip
from facts.toolkit.wav import write_wav

FPS = 60.0
RATE = 22050  # espeak-ng's rate: the encoder resamples to 48 kHz on the way
OPEN_FRAMES = 6


def _clicks(seconds: float, seed: int = 0) -> np.ndarray:
    """Irregular click frames, at least 0.5 s apart, over ``seconds``."""
    rng = np.random.default_rng(seed)
    gaps = rng.integers(30, 150, size=int(seconds * FPS / 30))
    frames = 20 + np.cumsum(gaps)
    return frames[frames < seconds * FPS - 2 * OPEN_FRAMES]


def _take(folder: Path, seconds: float) -> tuple[Path, Path, np.ndarray]:
    """A take whose jaw opens at each click frame for OPEN_FRAMES frames, and audio clicking at those frames."""
    clicks = _clicks(seconds)
    n = int(seconds * FPS)
    jaw = np.zeros(n, np.float32)
    for f in clicks:
        jaw[f : f + OPEN_FRAMES] = 1.0
    take = write_clip(Clip(jaw[:, None], ("jawOpen",), FPS), folder / "clicks.npz")
    audio = np.zeros(round(seconds * RATE), np.float32)
    burst = 0.8 * np.sin(2 * np.pi * 2000 * np.arange(round(0.004 * RATE)) / RATE).astype(np.float32)
    for f in clicks:
        k = round(f / FPS * RATE)
        audio[k : k + len(burst)] = burst
    wav = write_wav(folder / "clicks.wav", audio, RATE)
    return take, wav, clicks


def _decode(path: Path) -> tuple[list[float], list[np.ndarray], np.ndarray, np.ndarray, dict]:
    """(frame times, frames, audio sample times, audio samples, facts about the streams) of a video file."""
    import av

    with av.open(str(path)) as container:
        v, a = container.streams.video[0], container.streams.audio[0]
        info = {"video": v.codec_context.name, "audio": a.codec_context.name, "rate": float(v.average_rate),
                "comment": container.metadata.get("comment") or container.metadata.get("COMMENT")}
        times, frames = [], []
        for frame in container.decode(v):
            times.append(float(frame.time))
            frames.append(frame.to_ndarray(format="rgb24"))
        container.seek(0)
        t_parts, x_parts = [], []
        for frame in container.decode(a):
            x = frame.to_ndarray().reshape(-1)
            t_parts.append(frame.time + np.arange(len(x)) / frame.sample_rate)
            x_parts.append(x)
    return times, frames, np.concatenate(t_parts), np.concatenate(x_parts), info


def _onsets(active: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Times where ``active`` turns on."""
    on = np.flatnonzero(active[1:] & ~active[:-1]) + 1
    return times[on]


def _offsets(path: Path) -> tuple[np.ndarray, np.ndarray, dict, list[np.ndarray]]:
    """(times the mouth is seen opening, times clicks are heard, stream facts, frames)."""
    times, frames, t_audio, x, info = _decode(path)
    top = bar_height(32)
    faces = np.stack(frames)[:, top : top + 32].astype(np.int16)  # the 32 px face under its caption
    change = np.abs(faces - faces[0]).mean(axis=(1, 2, 3))
    opened = _onsets(change > 0.5 * change.max(), np.asarray(times))
    loud = np.abs(x) > 0.3 * np.abs(x).max()
    # one onset per click: ignore samples within 50 ms of a louder one before
    heard = []
    for t in t_audio[loud]:
        if not heard or t - heard[-1] > 0.05:
            heard.append(t)
    return opened, np.asarray(heard), info, frames


@pytest.fixture(scope="module")
def minute(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    """A 60 s take with clicks, rendered through the CLI to MP4 (H.264 + AAC) with its audio."""
    pytest.importorskip("av", reason="PyAV is not installed (pip install 'facts[video]')")
    folder = tmp_path_factory.mktemp("minute")
    take, wav, clicks = _take(folder, 60.0)
    out = folder / "clicks.mp4"
    assert main(["preview", str(take), "-o", str(out), "--audio", str(wav), "--size", "32", "--flat"]) == 0
    return out, clicks


def test_audio_and_picture_stay_in_sync_over_a_minute(minute: tuple[Path, np.ndarray]) -> None:
    path, clicks = minute
    opened, heard, info, frames = _offsets(path)
    assert info["video"] == "h264" and info["audio"] == "aac" and info["rate"] == FPS
    assert info["comment"] == "facts facts.video 1"
    assert len(frames) == 3600
    assert len(opened) == len(heard) == len(clicks) > 30
    np.testing.assert_allclose(opened, clicks / FPS, atol=1e-6)  # the picture shows frame i at i / fps
    offset = opened - heard
    print(f"\naudio/video offset over {len(clicks)} clicks in 60 s: mean {offset.mean() * 1000:+.2f} ms, "
          f"max |offset| {np.abs(offset).max() * 1000:.2f} ms (one frame: {1000 / FPS:.2f} ms)")
    assert np.abs(offset).max() < 1 / FPS
    # no drift: the last clicks are as much in sync as the first
    assert abs(offset[-5:].mean() - offset[:5].mean()) < 0.25 / FPS


def test_webm_is_in_sync_too(tmp_path: Path) -> None:
    pytest.importorskip("av", reason="PyAV is not installed (pip install 'facts[video]')")
    take, wav, clicks = _take(tmp_path, 10.0)
    out = tmp_path / "clicks.webm"
    assert main(["preview", str(take), "-o", str(out), "--audio", str(wav), "--size", "32", "--flat"]) == 0
    opened, heard, info, _ = _offsets(out)
    assert info["video"] == "vp9" and info["audio"] == "opus"
    assert len(opened) == len(heard) == len(clicks)
    assert np.abs(opened - heard).max() < 1 / FPS


def test_video_layout_captions_time_code_and_viseme(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Three panels under their captions; the bar below shows the time code and, from --aligned, the viseme."""
    pytest.importorskip("av", reason="PyAV is not installed (pip install 'facts[video]')")
    n, size = 30, 32
    ramp = Clip(np.linspace(0, 1, n, dtype=np.float32)[:, None], ("jawOpen",), FPS)
    takes = [write_clip(ramp, tmp_path / f"{k}.npz") for k in ("a", "b", "c")]
    probs = np.zeros((n, N_VISEMES), np.float32)
    probs[: n // 2, 0] = 1
    probs[n // 2 :, BILABIAL] = 1
    aligned = write_aligned(tmp_path / "a.aligned.npz",
                            AlignedTake(np.zeros((n, 1), np.float32), probs, np.arange(n) / FPS, FPS, ("x",), "test"))
    out = tmp_path / "three.mp4"
    argv = ["preview", *map(str, takes), "-o", str(out), "--size", str(size), "--aligned", str(aligned),
            "--label", "source", "--label", "happy", "--label", "true happy"]
    assert main(argv) == 0
    assert "30 frames (0.50 s at 60 fps), 3 panel(s) of 32x32, no sound" in capsys.readouterr().out
    import av

    with av.open(str(out)) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    # too narrow for the clock and the viseme side by side: they take two lines
    assert len(frames) == n and frames[0].shape == (bar_height(size) + size + bar_height(size, 2), 3 * size + 8, 3)
    # the viseme's line changes when the viseme does (sil -> p b m), and only then (lossy coding: a tolerance)
    second = bar_height(size, 2) - bar_height(size)
    foot = [f[-second:].astype(int) for f in frames]
    change = [np.abs(foot[i] - foot[i - 1]).mean() for i in range(1, n)]
    assert change[n // 2 - 1] > 10 * max(change[: n // 2 - 1] + change[n // 2 :])


@pytest.mark.parametrize(("size", "lines"), [(32, 2), (200, 1)])
def test_compose_places_captions_and_bar(size: int, lines: int) -> None:
    panels = np.full((2, size, size, 3), 90, np.uint8)
    head, foot = bar_height(size), bar_height(size, lines)
    frame = compose(panels, ["left", "right"], "00:00:01:14  F 74", "p")
    assert frame.shape == (head + size + foot, 2 * size + 4, 3)
    ink = frame.max(-1) > 120  # captions are light on black; the panels are grey 90
    assert ink[:head, :size].any() and ink[:head, size + 4 :].any()  # a caption over each panel
    assert not ink[head : head + size].any()  # nothing drawn on the faces
    assert ink[head + size :, : size // 2].any()  # the time code
    plain = compose(panels, ["left", "right"], "00:00:01:14  F 74", None)
    assert plain.shape == (head + size + bar_height(size), 2 * size + 4, 3)
    other = compose(panels, ["left", "right"], "00:00:01:14  F 74", "sil")
    assert other.shape == frame.shape and (other != frame).any()  # the viseme is written


@pytest.mark.parametrize(
    ("frame", "fps", "code"),
    [(0, 60, "00:00:00:00"), (74, 60, "00:00:01:14"), (59, 60, "00:00:00:59"), (60 * 3661 + 1, 60, "01:01:01:01"),
     (29, 29.97, "00:00:00:29"), (30, 29.97, "00:00:01:00"), (25, 25, "00:00:01:00")],
)
def test_time_code(frame: int, fps: float, code: str) -> None:
    assert time_code(frame, fps) == code


def test_every_viseme_has_words_the_font_can_draw() -> None:
    assert set(VISEME_WORDS) == set(VISEMES)
    assert all(w.replace(" ", "").isalpha() and w.isupper() for w in VISEME_WORDS.values())
    track = VisemeTrack(np.array([0, BILABIAL]), 60.0)
    assert (track.at(0.0), track.at(1 / 60), track.at(5.0), track.at(-1.0)) == ("sil", "p", "sil", "sil")


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 400),
    start=st.floats(0, 3),
    seconds=st.floats(0.001, 3),
    offset=st.floats(-2, 2),
)
def test_audio_span_is_the_audio_on_the_animation_clock(n: int, start: float, seconds: float, offset: float) -> None:
    rate = 100
    x = np.arange(1, n + 1, dtype=np.float32)
    span = audio_span(x, rate, start, seconds, offset)
    assert span.shape == (round(seconds * rate),)
    first = round((start - offset) * rate)
    for i, v in enumerate(span):
        k = first + i
        assert v == (x[k] if 0 <= k < n else 0.0)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["-o", "x.avi"], "x.avi: -o writes a video or an animated GIF, so name it .mp4, .webm, .gif"),
        (["-o", "x.gif", "--audio", "a.wav"], "--audio goes into a video: name -o FILE.mp4"),
        (["-o", "x.mp4", "--label", "one", "--label", "two"], "--label was given 2 time(s) for 1 take(s)"),
        (["-o", "x.mp4", "--fps", "300"], "--fps must be in (0, 240]"),
        (["-o", "x.mp4", "--start", "99"], "start time 99 s is past the end"),
        (["-o", "x.mp4", "--audio", "no/such.wav"], "no/such.wav: no such audio file"),
    ],
)
def test_video_errors_are_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    pytest.importorskip("av", reason="PyAV is not installed (pip install 'facts[video]')")
    monkeypatch.chdir(tmp_path)
    take = write_clip(Clip(np.zeros((10, 1), np.float32), ("jawOpen",), FPS), tmp_path / "t.npz")
    assert main(["preview", str(take), *extra]) == 1
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
    assert not list(tmp_path.glob("x.*"))


def test_without_pyav_the_error_names_the_extra(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "av", None)  # makes `import av` fail
    take = write_clip(Clip(np.zeros((10, 1), np.float32), ("jawOpen",), FPS), tmp_path / "t.npz")
    assert main(["preview", str(take), "-o", str(tmp_path / "x.mp4")]) == 1
    err = capsys.readouterr().err.strip()
    assert "pip install 'facts[video]'" in err and "\n" not in err
    assert not (tmp_path / "x.mp4").exists()
