"""``report.html``: the Markdown subset it renders, the page ``facts evaluate`` writes, and that page in a real browser.

The browser test drives Debian's ``chromium`` through Playwright's ``executable_path`` (no browser
download) and skips, saying why, where either is missing.
"""

from __future__ import annotations

import re
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from facts.cli import main
from facts.datasets.store import open_dataset
from facts.evaluation.html_report import markdown_to_html, write_videos
from facts.evaluation.runner import Evaluation, Example
from facts.train.checkpoint import save_checkpoint
from facts.train.networks import NetSpec, build_network
from facts.train.trainer import data_info

CHROMIUM = Path("/usr/bin/chromium")
BROWSER_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run",
                "--enable-blink-features=AudioVideoTracks"]  # exposes video.audioTracks, to count them
_TAGS = re.compile(r"</?(p|h[1-6]|ul|li|table|thead|tbody|tr|th|td|code|strong|figure|figcaption|img|video|source|a)"
                   r"(\s+[a-z]+=\"[^\"<>]*\")*\s*>")


def test_markdown_subset_renders_tables_figures_and_videos() -> None:
    page = markdown_to_html([
        "# Title", "", "Model `m.onnx` on **val**.", "",
        "| metric | captured | transferred |", "| --- | ---: | :---: |", "| style <acc> | 0.5 | - |", "",
        "![curves](curves.png)", "",
        "[![take a: source | transferred](videos/a.png)](videos/a.mp4)", "",
        "- one", "- two `x`",
    ])
    assert "<h1>Title</h1>" in page
    assert "<p>Model <code>m.onnx</code> on <strong>val</strong>.</p>" in page
    assert '<th class="right">captured</th>' in page and '<td class="center">-</td>' in page
    assert "<td>style &lt;acc&gt;</td>" in page
    assert '<figure><img src="curves.png" alt="curves"></figure>' in page
    assert '<video controls preload="auto" poster="videos/a.png"><source src="videos/a.mp4" type="video/mp4">' in page
    assert "<ul><li>one</li><li>two <code>x</code></li></ul>" in page


@settings(max_examples=200, deadline=None)
@given(st.lists(st.text(alphabet=st.characters(codec="utf-8"), max_size=40), max_size=8))
def test_markdown_never_passes_markup_through(lines: list[str]) -> None:
    """Whatever the text, the only tags in the output are the converter's own, and no text is lost."""
    page = markdown_to_html(lines)
    assert "<" not in _TAGS.sub("", page) and ">" not in _TAGS.sub("", page)
    words = {w for line in lines for w in re.findall(r"[A-Za-z0-9]{3,}", line)}
    assert all(w in page for w in words)


def _example(n: int = 12) -> Example:
    jaw = np.linspace(0, 1, n, dtype=np.float32)[:, None]
    return Example("t1", ("jawOpen",), 60.0, jaw, jaw * 0.5, jaw, np.zeros(n, np.int64),
                   {"emotion": "neutral"}, {"emotion": "happy"})


def test_videos_without_pyav_leave_a_note(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "av", None)
    md, notes = write_videos(tmp_path, Evaluation({}, _example(), [], [_example()]), {})
    assert md == [] and len(notes) == 1 and "pip install 'facts[video]'" in notes[0]
    assert not (tmp_path / "videos").exists()


def test_a_take_without_audio_gets_a_silent_video_and_a_note(tmp_path: Path) -> None:
    pytest.importorskip("av", reason="PyAV is not installed (pip install 'facts[video]')")
    md, notes = write_videos(tmp_path, Evaluation({}, None, [], [_example()]), {})
    assert notes == ["take t1: the manifest gives no audio, so its video is silent"]
    line = next(m for m in md if m.startswith("[!["))
    assert line == ("[![take t1: source neutral | transferred happy | true happy (0.2 s, no audio in the manifest)]"
                    "(videos/t1-to-happy.png)](videos/t1-to-happy.mp4)")
    assert (tmp_path / "videos" / "t1-to-happy.mp4").stat().st_size > 0
    assert (tmp_path / "videos" / "t1-to-happy.png").stat().st_size > 0


# --- a report written by facts evaluate, on a tiny paired corpus ---------------------------------


def _checkpoint(path: Path, store, kind: str, seed: int, config: dict) -> Path:
    torch.manual_seed(seed)
    sizes = tuple(len(labels) for _, labels in store.style_axes)
    net_kind = {"stargan": "generator", "viseme": "viseme", "style": "style"}[kind]
    net = build_network(NetSpec(kind=net_kind, n_controls=len(store.control_names), axis_sizes=sizes,
                                hidden=8, enc_blocks=1, dec_blocks=1))
    return save_checkpoint(path, kind, {net_kind: net}, data_info(store), config, step=1)


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``facts evaluate`` with pictures and videos of one held-out take of a 2-sentence synthetic corpus."""
    pytest.importorskip("av", reason="PyAV is not installed (pip install 'facts[video]')")
    pytest.importorskip("matplotlib", reason="matplotlib is not installed (pip install 'facts[plots]')")
    root = tmp_path_factory.mktemp("html")
    assert main(["synth", "-o", str(root / "corpus"), "--sentences", "2", "--actors", "1",
                 "--emotions", "neutral,happy", "--workers", "1"]) == 0
    manifest = root / "corpus" / "manifest.csv"
    assert main(["align", "--manifest", str(manifest), "--source", "textgrid"]) == 0
    assert main(["build-dataset", str(manifest), "-o", str(root / "data"), "--holdout-sentences", "1",
                 "--styles", "emotion"]) == 0
    store = open_dataset(root / "data")
    v = _checkpoint(root / "v.safetensors", store, "viseme", 1, {"window": 30})
    e = _checkpoint(root / "e.safetensors", store, "style", 2, {"window": 30})
    g = _checkpoint(root / "g.safetensors", store, "stargan", 3,
                    {"window": 30, "viseme_checkpoint": str(v), "style_checkpoint": str(e)})
    out = root / "report"
    assert main(["evaluate", str(g), str(root / "data"), "-o", str(out), "--max-takes", "1"]) == 0
    return out / "report.html"


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[tuple[str, str]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            if name in ("src", "href", "poster") and value:
                self.links.append((tag, value))


def test_report_html_is_offline_and_complete(report: Path) -> None:
    import av

    text = report.read_text(encoding="utf-8")
    assert text.startswith("<!doctype html>") and 'content="facts facts.report-html 1"' in text
    assert "<script" not in text
    parser = _Links()
    parser.feed(text)
    links = [v for _, v in parser.links if v != "data:,"]
    assert links and not [v for v in links if re.match(r"^[a-z]+:|^/", v)]  # relative only: nothing fetched
    for v in links:
        assert (report.parent / v).is_file(), v
    # the metrics and confusion tables, the curve plot, and a video per held-out take, each with sound
    assert text.count("<table>") >= 2 and 'src="curves.png"' in text
    videos = sorted({v for tag, v in parser.links if v.endswith(".mp4")})
    assert len(videos) == 1  # one video per take measured
    for v in videos:
        with av.open(str(report.parent / v)) as c:
            assert c.streams.audio and c.streams.video and c.streams.video[0].codec_context.name == "h264"
    md = (report.parent / "report.md").read_text(encoding="utf-8")
    assert "## Videos" in md and f"]({videos[0]})" in md


def test_report_opens_in_chromium(report: Path, tmp_path: Path) -> None:
    """No console errors, every image and video loads, a video plays with sound, the page is not blank."""
    if not CHROMIUM.exists():
        pytest.skip(f"Debian's chromium is not installed at {CHROMIUM} (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install playwright)")
    from PIL import Image

    problems: list[str] = []
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=BROWSER_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 900})
            page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: problems.append(str(e)))
            page.on("requestfailed", lambda r: problems.append(f"failed to load {r.url}"))
            page.goto(report.as_uri(), wait_until="load")
            images = page.evaluate("[...document.images].map(i => [i.getAttribute('src'), i.complete, i.naturalWidth])")
            assert images and all(done and width > 0 for _, done, width in images), images
            page.wait_for_function(
                "[...document.querySelectorAll('video')].every(v => v.readyState >= 2 || v.error)", timeout=15000)
            videos = page.evaluate("[...document.querySelectorAll('video')].map(v => "
                                   "[v.currentSrc, v.error && v.error.code, v.videoWidth, v.duration])")
            assert len(videos) == 1 and all(err is None and width > 0 and dur > 0.5 for _, err, width, dur in videos)
            played = page.evaluate("""async () => {
                const v = document.querySelector('video');
                v.muted = true;  // a page may start muted playback without a click
                await v.play();
                const t0 = v.currentTime;
                await new Promise(r => setTimeout(r, 700));
                return [t0, v.currentTime, v.audioTracks.length, v.webkitAudioDecodedByteCount, v.paused];
            }""")
            t0, t1, tracks, audio_bytes, paused = played
            assert not paused and t1 > t0 + 0.2, played  # the current time advances
            assert tracks == 1 and audio_bytes > 0, played  # the audio track is there and decoded
            shot = tmp_path / "report.png"
            page.screenshot(path=str(shot), full_page=True)
        finally:
            browser.close()
    assert not problems, problems
    pixels = np.asarray(Image.open(shot).convert("RGB"))
    assert pixels.shape[0] > 900 and pixels.std() > 20  # a long page with text, tables, plots and faces
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 500
