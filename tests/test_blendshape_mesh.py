"""The blendshape face mesh: loading, posing by name, and the midline lip gap."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
from facts.toolkit.arkit import ARKIT_52
from facts.toolkit.clip import Clip
from facts.toolkit.errors import FactsError, FormatError

MM = 1e-3


@pytest.fixture(scope="module")
def mesh(samples: Path) -> BlendshapeMesh:
    return BlendshapeMesh.load(samples / "meshes" / "arkit-said")


def _pose(mesh: BlendshapeMesh, **weights: float) -> np.ndarray:
    names = list(weights)
    return mesh.apply(np.array([[weights[n] for n in names]], dtype=np.float32), names)


def test_bundled_mesh_loads_with_expected_shapes(mesh: BlendshapeMesh, samples: Path) -> None:
    assert mesh.neutral.shape == (1220, 3) and mesh.faces.shape == (2304, 3)
    assert mesh.deltas.shape == (51, 1220, 3)
    assert set(mesh.names) == set(ARKIT_52) - {"tongueOut"}
    assert list(mesh.names) == [n for n in ARKIT_52 if n in mesh.names]  # ARKit order
    # metres: a face is 10-25 cm tall
    assert 0.10 < np.ptp(mesh.neutral[:, 1]) < 0.25
    target = trimesh.load(
        samples / "meshes/arkit-said/ARKit_blendshapes/jawOpen.obj", force="mesh", process=False, maintain_order=True
    )
    np.testing.assert_allclose(
        mesh.deltas[mesh.names.index("jawOpen")], np.asarray(target.vertices) - mesh.neutral, atol=1e-6
    )


def test_default_mesh_dir_is_the_bundled_mesh(samples: Path) -> None:
    assert default_mesh_dir() == (samples / "meshes" / "arkit-said").resolve()


def test_apply_is_neutral_plus_weighted_deltas_and_matches_case_insensitively(mesh: BlendshapeMesh) -> None:
    rng = np.random.default_rng(0)
    w = rng.random((4, 3)).astype(np.float32)
    names = ["JawOpen", "MOUTHSMILELEFT", "browInnerUp"]
    got = mesh.apply(w, names)
    ks = [mesh.names.index(n) for n in ("jawOpen", "mouthSmileLeft", "browInnerUp")]
    want = mesh.neutral + np.einsum("fk,kvc->fvc", w, mesh.deltas[ks])
    assert got.shape == (4, 1220, 3)
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_match_reports_ignored_controls_and_missing_targets(mesh: BlendshapeMesh) -> None:
    m = mesh.match(["JawOpen", "HeadYaw", "tongueOut", "jawopen"])
    assert m.n_matched == 1
    assert m.ignored == ("HeadYaw", "tongueOut", "jawopen")  # a second spelling of jawOpen too
    assert "mouthClose" in m.missing and "jawOpen" not in m.missing
    assert "3 controls" in m.note() and "HeadYaw" in m.note()
    w = mesh.target_weights(
        np.array([[0.5, 9.0, 9.0, 9.0]], np.float32), ["JawOpen", "HeadYaw", "tongueOut", "jawopen"]
    )
    assert w[0, mesh.names.index("jawOpen")] == 0.5 and np.count_nonzero(w) == 1


def test_clip_without_matching_controls_lists_expected_names(mesh: BlendshapeMesh) -> None:
    clip = Clip(np.zeros((2, 2)), ("brow_lower_l", "tooth_d"), 30, source=Path("take.csv"))
    with pytest.raises(FactsError, match=r"take.csv: none of its 2 controls.*jawOpen.*mouthClose"):
        mesh.apply_clip(clip)


def test_lip_pair_is_on_the_midline_upper_above_lower(mesh: BlendshapeMesh) -> None:
    upper, lower, axis = mesh.lip_pair
    assert abs(mesh.neutral[upper, 0]) < 1e-4 and abs(mesh.neutral[lower, 0]) < 1e-4
    assert mesh.neutral[upper, 1] > mesh.neutral[lower, 1]
    assert axis[1] > 0.5 and abs(np.linalg.norm(axis) - 1) < 1e-9


def test_lip_gap_neutral_closed_jaw_open_wide_mouth_close_closes(mesh: BlendshapeMesh) -> None:
    assert mesh.midline_lip_gap(mesh.neutral) < 3 * MM
    assert mesh.midline_lip_gap(_pose(mesh, jawOpen=1.0))[0] > 8 * MM
    assert mesh.midline_lip_gap(_pose(mesh, jawOpen=1.0, mouthClose=1.0))[0] < 3 * MM
    assert mesh.midline_lip_gap(_pose(mesh, jawOpen=0.5, mouthClose=0.5))[0] < 3 * MM
    # lips pressed through each other (mouthClose without jawOpen) read as closed, not open
    assert mesh.midline_lip_gap(_pose(mesh, mouthClose=1.0))[0] == 0.0


def test_lip_gap_grows_with_jaw_open(mesh: BlendshapeMesh) -> None:
    w = np.linspace(0, 1, 11, dtype=np.float32)[:, None]
    gap = mesh.midline_lip_gap(mesh.apply(w, ["jawOpen"]))
    assert gap.shape == (11,)
    assert np.all(np.diff(gap) > 0)
    assert gap[3] > 8 * MM  # jawOpen 0.3 is already an open vowel


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    lines = [f"v {x} {y} {z}" for x, y, z in vertices] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def _toy_mouth(folder: Path) -> tuple[int, int]:
    """Two lip strips 1 mm apart at rest; jawOpen drops the lower one 20 mm. Returns (upper, lower) midline ids."""
    xs = np.linspace(-0.02, 0.02, 5)
    rows = [0.010, 0.0005, -0.0005, -0.010]  # upper lip outer, upper inner, lower inner, lower outer
    v = np.array([[x, y, 0.0] for y in rows for x in xs])
    faces = []
    for r in (0, 2):
        for i in range(4):
            a, b, c, d = r * 5 + i, r * 5 + i + 1, (r + 1) * 5 + i, (r + 1) * 5 + i + 1
            faces += [(a, c, b), (b, c, d)]
    faces = np.array(faces)
    folder.mkdir()
    _write_obj(folder / "Neutral.obj", v, faces)
    opened = v.copy()
    opened[10:, 1] -= 0.02
    _write_obj(folder / "JawOpen.obj", opened, faces)
    smile = v.copy()
    smile[:, 0] *= 1.1
    _write_obj(folder / "mouthSmileLeft.obj", smile, faces)
    return 1 * 5 + 2, 2 * 5 + 2


def test_user_mesh_folder_lip_pair_from_geometry(tmp_path: Path) -> None:
    upper, lower = _toy_mouth(tmp_path / "face")
    mesh = BlendshapeMesh.load(tmp_path / "face")
    assert mesh.names == ("JawOpen", "mouthSmileLeft")  # ARKit order, the file's own spelling
    assert mesh.lip_pair[:2] == (upper, lower)
    gap = mesh.midline_lip_gap(mesh.apply(np.array([[0.0], [1.0]], np.float32), ["jawopen"]))
    np.testing.assert_allclose(gap, [0.001, 0.021], atol=1e-6)


def test_vertex_count_mismatch_names_the_file(tmp_path: Path) -> None:
    _toy_mouth(tmp_path / "face")
    _write_obj(tmp_path / "face" / "mouthClose.obj", np.zeros((3, 3)), np.array([[0, 1, 2]]))
    with pytest.raises(FormatError, match=r"mouthClose\.obj: 3 vertices but Neutral\.obj has 20"):
        BlendshapeMesh.load(tmp_path / "face")


def test_missing_folder_and_missing_neutral_are_one_line_errors(tmp_path: Path, samples: Path) -> None:
    with pytest.raises(FactsError, match="mesh folder not found"):
        BlendshapeMesh.load(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FactsError, match="no Neutral.obj"):
        BlendshapeMesh.load(tmp_path / "empty")
    only = tmp_path / "only"
    only.mkdir()
    shutil.copy(samples / "meshes/arkit-said/ARKit_blendshapes/Neutral.obj", only / "Neutral.obj")
    with pytest.raises(FactsError, match="no blendshape target OBJs"):
        BlendshapeMesh.load(only)


def test_mesh_without_opening_shape_cannot_locate_lips(tmp_path: Path) -> None:
    _toy_mouth(tmp_path / "face")
    (tmp_path / "face" / "JawOpen.obj").unlink()
    mesh = BlendshapeMesh.load(tmp_path / "face")
    with pytest.raises(FactsError, match="needs a jawOpen"):
        mesh.midline_lip_gap(mesh.neutral)
