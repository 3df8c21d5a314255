"""``facts preview`` and ``facts export-mesh`` end to end on the bundled take and mesh."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from facts.cli import main
from facts.render.gltf import accessor_array, read_glb
from facts.toolkit.formats import read_clip, write_clip

Image = pytest.importorskip("PIL.Image")


@pytest.fixture(scope="module")
def takes(samples: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 1 s slice of the real Live Link Face take, and a 'transferred' copy with a wider jaw."""
    folder = tmp_path_factory.mktemp("takes")
    clip = read_clip(samples / "livelinkface" / "S07-001.csv")
    short = clip.replace(values=clip.values[300:330].copy(), extras={})
    other = short.values.copy()
    other[:, short.index("JawOpen")] += np.linspace(0, 0.8, short.n_frames)
    return write_clip(short, folder / "source.npz"), write_clip(short.replace(values=other), folder / "transferred.npz")


def _frames(path: Path) -> list[np.ndarray]:
    im = Image.open(path)
    out = []
    for i in range(im.n_frames):
        im.seek(i)
        out.append(np.asarray(im.convert("RGB")))
    return out


def test_preview_side_by_side_gif(takes: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src, out = takes
    gif = tmp_path / "p.gif"
    argv = ["preview", str(src), str(out), "-o", str(gif), "--size", "64", "--fps", "20", "--seconds", "0.5"]
    assert main([*argv, "--no-labels"]) == 0
    frames = _frames(gif)
    assert len(frames) == 10 and frames[0].shape == (64, 2 * 64 + 4, 3)
    assert "wrote" in capsys.readouterr().out
    left, right = frames[-1][:, :64], frames[-1][:, 68:]
    assert (left != right).any()  # the transferred jaw is open by now
    assert (frames[0][:, :64] == frames[0][:, 68:]).all()  # both start from the same pose
    assert (frames[0][:, 68:] != frames[-1][:, 68:]).any()  # and it opens over time
    # with labels (the default): take names at the top of each panel, the time under the first
    assert main(argv) == 0
    labelled = _frames(gif)
    ink = (np.abs(labelled[0].astype(int) - frames[0]) > 60).any(axis=-1)  # the captions (palettes differ a little)
    assert ink[:12, :64].any() and ink[:12, 68:].any() and ink[-12:, :64].any() and not ink[-12:, 68:].any()
    assert not ink[12:-12].any()


def test_preview_png_strip_only(takes: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    src, out = takes
    assert (
        main(
            [
                "preview",
                str(src),
                str(out),
                "--png-strip",
                "s.png",
                "--strip-frames",
                "3",
                "--size",
                "48",
                "--seconds",
                "0.5",
            ]
        )
        == 0
    )
    assert not (tmp_path / "preview.gif").exists()
    png = Image.open(tmp_path / "s.png")
    assert png.size == (3 * 48 + 2 * 4, 2 * 48 + 4)


def test_preview_real_live_link_face_take(samples: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gif = tmp_path / "one.gif"
    assert (
        main(
            [
                "preview",
                str(samples / "livelinkface" / "S07-001.csv"),
                "-o",
                str(gif),
                "--size",
                "40",
                "--start",
                "10",
                "--seconds",
                "0.2",
                "--flat",
            ]
        )
        == 0
    )
    assert len(_frames(gif)) == 6
    assert "HeadYaw" in capsys.readouterr().err  # ignored controls are reported


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--seconds", "0"], "--seconds must be a positive number"),
        (["--seconds", "-2"], "--seconds must be a positive number"),
        (["--start", "99"], "start time 99 s is past the end"),
        (["--fps", "60"], "--fps must be in (0, 50]"),
        (["--mesh", "no/such/mesh"], "no/such/mesh: mesh folder not found"),
        (["--png-strip", "strip.gif"], "strip.gif: --png-strip writes a PNG"),
    ],
)
def test_preview_errors_are_one_line(
    takes: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    assert main(["preview", str(takes[0]), "-o", str(tmp_path / "x.gif"), *extra]) == 1
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
    assert not (tmp_path / "x.gif").exists()


def test_output_named_for_another_format_is_refused(
    takes: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["preview", str(takes[0]), "-o", str(tmp_path / "x.png")]) == 1
    assert "-o writes a video or an animated GIF, so name it .mp4, .webm, .gif" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_clip_without_matching_controls_lists_expected_names(
    samples: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["preview", str(samples / "facegood" / "facegood_1114_2_01.csv"), "-o", str(tmp_path / "x.gif")]) == 1
    err = capsys.readouterr().err.strip()
    assert "none of its" in err and "jawOpen" in err and "mouthClose" in err and "\n" not in err


@pytest.mark.parametrize("command", ["preview", "export-mesh"])
def test_help_has_an_example(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = capsys.readouterr().out
    assert "example" in text and f"facts {command} " in text


def test_export_mesh_glb_animates_the_clip(takes: tuple[Path, Path], tmp_path: Path) -> None:
    src, _ = takes
    glb_path = tmp_path / "a.glb"
    assert main(["export-mesh", str(src), "-o", str(glb_path)]) == 0
    glb = read_glb(glb_path)
    names = glb.doc["meshes"][0]["extras"]["targetNames"]
    sampler = glb.doc["animations"][0]["samplers"][0]
    w = accessor_array(glb, sampler["output"]).reshape(-1, len(names))
    clip = read_clip(src)
    assert w.shape[0] == clip.n_frames
    np.testing.assert_array_equal(w[:, names.index("jawOpen")], clip.column("JawOpen"))
    assert accessor_array(glb, sampler["input"])[-1] == pytest.approx((clip.n_frames - 1) / clip.fps)
    assert struct.unpack_from("<4s", glb_path.read_bytes())[0] == b"glTF"


def test_export_mesh_obj_sequence(takes: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src, _ = takes
    out = tmp_path / "frames"
    assert main(["export-mesh", str(src), "-o", str(out), "--format", "obj", "--fps", "10"]) == 0
    assert len(list(out.glob("frame_*.obj"))) == 10  # 1 s at 10 fps
    assert main(["export-mesh", str(src), "-o", str(out), "--format", "obj"]) == 1
    assert "already exists" in capsys.readouterr().err
    assert main(["export-mesh", str(src), "-o", str(tmp_path / "a.obj"), "--format", "obj"]) == 1
    assert main(["export-mesh", str(src), "-o", str(tmp_path / "a.gltf"), "--format", "glb"]) == 1
    assert "must end in .glb" in capsys.readouterr().err


def test_render_takes_in_memory(samples: Path) -> None:
    from facts.render.blendshape_mesh import BlendshapeMesh
    from facts.render.takes import render_takes
    from facts.toolkit.clip import Clip
    from facts.toolkit.errors import FactsError

    mesh = BlendshapeMesh.load(samples / "meshes" / "arkit-said")
    ramp = Clip(np.linspace(0, 1, 20, dtype=np.float32)[:, None], ("jawOpen",), 20)
    still = Clip(np.zeros((20, 1), np.float32), ("JawOpen",), 20)
    panels = render_takes(mesh, [ramp, still], ["ramp", "still"], fps=10, seconds=0.5, size=32, captions=False)
    assert panels.shape == (5, 2, 32, 32, 3) and panels.dtype == np.uint8
    assert (panels[0, 0] == panels[0, 1]).all() and (panels[-1, 0] != panels[-1, 1]).any()
    assert (panels[:, 1] == panels[0, 1]).all()  # the still take does not move
    with pytest.raises(FactsError, match="past the end"):
        render_takes(mesh, [ramp], ["ramp"], start=5.0, size=32)
