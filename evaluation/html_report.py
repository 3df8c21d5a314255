"""``report.html``: the evaluation report as one page that opens offline in any browser, with face videos.

- :func:`write_videos` renders, for a few held-out takes of an evaluation, the source, the
  transferred and the true target take side by side with the take's audio (MP4: H.264 +
  AAC, through :func:`facts.render.face_video.write_face_video`) into ``videos/``, each
  with a poster frame, and returns the Markdown that shows them: a poster image linked to
  its video, which Markdown viewers show as a picture that opens the video.
- :func:`markdown_to_html` turns the subset of Markdown that ``report.md`` is written in
  (headings, paragraphs, ``-`` lists, pipe tables with alignment, images, images linked to a
  video, inline code and bold) into HTML; everything else is text, escaped.
- :func:`write_html_report` writes ``report.html`` from the same lines as ``report.md``, so
  the two always say the same; a poster linked to a video becomes a ``<video>`` player.

The page is plain HTML with its own CSS: no script, no framework, no file outside the report
folder (every link is relative). It carries ``facts.report-html`` version 1 in a ``<meta>``
tag. Writes are atomic. Raises :class:`~facts.toolkit.errors.FactsError` from rendering;
without PyAV (the ``video`` extra) :func:`write_videos` writes nothing and says so in its
notes.
"""

from __future__ import annotations

import html
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FactsError, MissingDependencyError

SCHEMA = "facts.report-html"
VERSION = 1
HTML_FILE = "report.html"
VIDEO_DIR = "videos"
#: Panel size and the longest stretch of a take shown in the report's videos.
VIDEO_SIZE = 128
VIDEO_SECONDS = 6.0
_VIDEO_TYPES = {".mp4": "video/mp4", ".webm": "video/webm"}

_CSS = """
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: #1d2330;
       background: #f6f7f9; margin: 0; }
main { max-width: 1100px; margin: 0 auto; padding: 24px 28px 60px; background: #fff; min-height: 100vh; }
h1 { font-size: 26px; margin-top: 4px; } h2 { font-size: 20px; margin-top: 32px; border-bottom: 1px solid #dde1e7; }
table { border-collapse: collapse; margin: 12px 0; font-variant-numeric: tabular-nums; }
th, td { border: 1px solid #d5dae1; padding: 4px 10px; } th { background: #eef1f5; }
tr:nth-child(even) td { background: #fafbfc; }
.right { text-align: right; } .center { text-align: center; }
code { background: #eef1f5; padding: 1px 4px; border-radius: 3px; font-size: 90%; }
figure { margin: 14px 0; } figure img, figure video { max-width: 100%; height: auto; border: 1px solid #d5dae1; }
figure video { background: #000; } figcaption { color: #555d6b; font-size: 13px; }
"""

_IMAGE = re.compile(r"^!\[([^\]]*)\]\(([^)\s]+)\)$")
_LINKED_IMAGE = re.compile(r"^\[!\[([^\]]*)\]\(([^)\s]+)\)\]\(([^)\s]+)\)$")
_INLINE = re.compile(r"`([^`]+)`|\*\*(.+?)\*\*")


def _inline(text: str) -> str:
    """Escaped ``text`` with `code` and **bold** marked up."""
    out, at = [], 0
    for m in _INLINE.finditer(text):
        out.append(html.escape(text[at : m.start()]))
        out.append(f"<code>{html.escape(m[1])}</code>" if m[1] is not None else f"<strong>{html.escape(m[2])}</strong>")
        at = m.end()
    out.append(html.escape(text[at:]))
    return "".join(out)


def _cells(line: str) -> list[str]:
    body = line.strip()
    body = body[1:] if body.startswith("|") else body
    body = body[:-1] if body.endswith("|") else body
    return [c.strip() for c in body.split("|")]


def _table(rows: list[str]) -> list[str]:
    head, rule, body = _cells(rows[0]), _cells(rows[1]), [_cells(r) for r in rows[2:]]
    align = ["right" if r.endswith(":") and not r.startswith(":") else "center" if r.startswith(":") and
             r.endswith(":") else "" for r in rule]
    align += [""] * (len(head) - len(align))

    def cell(tag: str, text: str, k: int) -> str:
        cls = f' class="{align[k]}"' if k < len(align) and align[k] else ""
        return f"<{tag}{cls}>{_inline(text)}</{tag}>"

    out = ["<table>", "<thead><tr>" + "".join(cell("th", c, k) for k, c in enumerate(head)) + "</tr></thead>"]
    out.append("<tbody>")
    out += ["<tr>" + "".join(cell("td", c, k) for k, c in enumerate(r)) + "</tr>" for r in body]
    return out + ["</tbody>", "</table>"]


def _figure(line: str) -> str | None:
    """A figure for a line that is only an image, or an image linked to a video or a page."""
    m = _IMAGE.match(line)
    if m:
        alt, src = html.escape(m[1]), html.escape(m[2])
        return f'<figure><img src="{src}" alt="{alt}"></figure>'
    m = _LINKED_IMAGE.match(line)
    if not m:
        return None
    alt, poster, target = html.escape(m[1]), html.escape(m[2]), m[3]
    kind = _VIDEO_TYPES.get(Path(target).suffix.lower())
    if kind is None:
        return f'<figure><a href="{html.escape(target)}"><img src="{poster}" alt="{alt}"></a></figure>'
    return (f'<figure><video controls preload="auto" poster="{poster}"><source src="{html.escape(target)}" '
            f'type="{kind}"><a href="{html.escape(target)}">{alt}</a></video><figcaption>{alt}</figcaption></figure>')


def markdown_to_html(lines: Sequence[str]) -> str:
    """The HTML body for Markdown ``lines`` (the subset described in the module doc)."""
    out: list[str] = []
    para: list[str] = []
    items: list[str] = []
    rows: list[str] = []

    def flush() -> None:
        if para:
            out.append("<p>" + _inline(" ".join(para)) + "</p>")
            para.clear()
        if items:
            out.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in items) + "</ul>")
            items.clear()
        if rows:
            out.extend(_table(rows) if len(rows) >= 2 and set(rows[1].replace("|", "").strip()) <= set("-: ")
                       else ["<p>" + _inline(" ".join(rows)) + "</p>"])
            rows.clear()

    for raw in lines:
        for line in str(raw).split("\n"):
            text = line.strip()
            if not text:
                flush()
            elif text.startswith("|"):
                if para or items:
                    flush()
                rows.append(text)
            elif m := re.match(r"^(#{1,6})\s+(.*)$", text):
                flush()
                level = len(m[1])
                out.append(f"<h{level}>{_inline(m[2])}</h{level}>")
            elif text.startswith("- "):
                if para or rows:
                    flush()
                items.append(text[2:])
            elif (figure := _figure(text)) is not None:
                flush()
                out.append(figure)
            else:
                if items or rows:
                    flush()
                para.append(text)
    flush()
    return "\n".join(out)


def write_html_report(path: str | os.PathLike[str], lines: Sequence[str], title: str = "facts evaluate") -> Path:
    """Write ``report.html`` for the Markdown ``lines`` of ``report.md`` (atomically); return its path."""
    page = "\n".join([
        "<!doctype html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f'<meta name="generator" content="facts {SCHEMA} {VERSION}">',
        '<link rel="icon" href="data:,">',  # no favicon request: the page fetches nothing it does not hold
        f"<title>{html.escape(title)}</title>",
        f"<style>{_CSS}</style>",
        "</head>",
        "<body><main>",
        markdown_to_html(lines),
        "</main></body>",
        "</html>",
        "",
    ])
    with atomic_file(path) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return Path(path)


def _manifest_rows(dataset: str) -> dict[str, Any]:
    """The manifest rows (by take) the dataset was built from, where that manifest is still there."""
    from facts.datasets.store import open_dataset
    from facts.toolkit.manifest import read_manifest

    manifest = (open_dataset(dataset).meta.get("manifest") or {}).get("path") if dataset else None
    if not manifest or not Path(manifest).is_file():
        return {}
    return {r.take: r for r in read_manifest(manifest).rows}


def _take_audio(row: Any) -> tuple[np.ndarray, int, float] | None:
    """A manifest row's audio as (mono samples, rate, offset on the animation's clock), or None."""
    from facts.toolkit.wav import read_audio

    if row is None or row.audio is None or not Path(row.audio).is_file():
        return None
    sound = read_audio(row.audio, mono=True)
    return sound.samples, sound.rate, row.offset


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "take"


def _video(out: Path, ex: Any, row: Any, mesh: Any) -> tuple[list[str], str | None]:
    """One example's video and poster; returns its Markdown lines and a note (or None)."""
    from facts.render.face_video import VisemeTrack, face_frames, write_face_video
    from facts.render.image_io import write_png
    from facts.toolkit.clip import Clip

    changed = [k for k, v in ex.target_style.items() if ex.source_style.get(k) != v]
    src = ", ".join(ex.source_style[k] for k in changed) or "source"
    tgt = ", ".join(ex.target_style[k] for k in changed) or "target"
    clips = [Clip(ex.source, ex.names, ex.fps), Clip(ex.transferred, ex.names, ex.fps)]
    captions = [f"source {src}", f"transferred {tgt}"]
    if ex.truth is not None:
        clips.append(Clip(ex.truth, ex.names, ex.fps))
        captions.append(f"true {tgt}")
    visemes = VisemeTrack(np.asarray(ex.audio_visemes), ex.fps) if ex.audio_visemes is not None else None
    audio = _take_audio(row)
    name = _slug(f"{ex.take}-to-{tgt}")
    seconds = min(VIDEO_SECONDS, ex.source.shape[0] / ex.fps)
    path, n = write_face_video(out / VIDEO_DIR / f"{name}.mp4", mesh, clips, captions, fps=ex.fps,
                               seconds=seconds, size=VIDEO_SIZE, audio=audio, visemes=visemes)
    poster = next(face_frames(mesh, clips, captions, fps=ex.fps, first=n // 2, count=1, size=VIDEO_SIZE,
                              visemes=visemes))
    write_png(out / VIDEO_DIR / f"{name}.png", poster)
    what = " | ".join(captions)
    sound = "with its audio" if audio is not None else "no audio in the manifest"
    alt = f"take {ex.take}: {what} ({n / ex.fps:.1f} s, {sound})"
    note = None if audio is not None else f"take {ex.take}: the manifest gives no audio, so its video is silent"
    return [f"[![{alt}]({VIDEO_DIR}/{name}.png)]({VIDEO_DIR}/{name}.mp4)", ""], note


def write_videos(out: str | os.PathLike[str], evaluation: Any, metrics: dict[str, Any]) -> tuple[list[str], list[str]]:
    """Videos of ``evaluation.examples`` (else its one example) in ``out/videos``: (Markdown lines, notes)."""
    from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
    from facts.render.video import require_av

    examples = list(evaluation.examples or ([evaluation.example] if evaluation.example else []))
    if not examples:
        return [], []
    try:
        require_av()
    except MissingDependencyError as e:
        return [], [f"no videos: {e}"]
    out = Path(out)
    mesh = BlendshapeMesh.load(default_mesh_dir())
    rows = _manifest_rows(str(metrics.get("dataset") or ""))
    md = ["## Videos", "",
          "Held-out takes on the bundled ARKit face, side by side: the source, the transferred take and, where "
          "the corpus has it, the true take in the target style (time-matched to the source), with the source's "
          "audio; under the faces the time code and the viseme the audio says.", ""]
    notes: list[str] = []
    for ex in examples:
        try:
            lines, note = _video(out, ex, rows.get(ex.take), mesh)
        except FactsError as e:
            notes.append(f"the video of take {ex.take} failed: {e}")
            continue
        md += lines
        if note:
            notes.append(note)
    return md, notes
