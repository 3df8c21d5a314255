"""Animated-mesh export: the GLB parsed back chunk by chunk (and by trimesh), and OBJ sequences."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh

from facts.render.blendshape_mesh import BlendshapeMesh
from facts.render.gltf import SCHEMA, accessor_array, read_glb, write_glb
from facts.render.obj_sequence import frame_name, write_obj_sequence
from facts.toolkit.errors import FactsError, FormatError, SchemaVersionError


@pytest.fixture(scope="module")
def mesh(samples: Path) -> BlendshapeMesh:
    return BlendshapeMesh.load(samples / "meshes" / "arkit-said")


@pytest.fixture(scope="module")
def weights(mesh: BlendshapeMesh) -> np.ndarray:
    return np.random.default_rng(3).random((7, len(mesh.names))).astype(np.float32)


@pytest.fixture()
def glb_path(tmp_path: Path, mesh: BlendshapeMesh, weights: np.ndarray) -> Path:
    return write_glb(
        tmp_path / "anim.glb", mesh.neutral, mesh.faces, mesh.deltas, mesh.names, weights, 30.0, name="take"
    )


def test_glb_container_layout(glb_path: Path) -> None:
    data = glb_path.read_bytes()
    magic, version, total = struct.unpack_from("<4sII", data)
    assert (magic, version, total) == (b"glTF", 2, len(data))
    json_len, json_kind = struct.unpack_from("<I4s", data, 12)
    assert json_kind == b"JSON" and json_len % 4 == 0
    bin_len, bin_kind = struct.unpack_from("<I4s", data, 20 + json_len)
    assert bin_kind == b"BIN\x00" and bin_len % 4 == 0
    assert 28 + json_len + bin_len == len(data)
    doc = json.loads(data[20 : 20 + json_len])
    assert doc["buffers"] == [{"byteLength": bin_len}]
    for view in doc["bufferViews"]:
        assert view["byteOffset"] % 4 == 0 and view["byteOffset"] + view["byteLength"] <= bin_len


def test_glb_mesh_morph_targets_and_animation(glb_path: Path, mesh: BlendshapeMesh, weights: np.ndarray) -> None:
    glb = read_glb(glb_path)
    doc = glb.doc
    assert doc["asset"]["version"] == "2.0" and doc["asset"]["extras"] == {"schema": SCHEMA, "version": 1}
    prim = doc["meshes"][0]["primitives"][0]
    pos = doc["accessors"][prim["attributes"]["POSITION"]]
    assert pos["count"] == 1220 and pos["type"] == "VEC3"
    np.testing.assert_allclose(pos["min"], mesh.neutral.min(axis=0))
    np.testing.assert_allclose(pos["max"], mesh.neutral.max(axis=0))
    np.testing.assert_array_equal(accessor_array(glb, prim["attributes"]["POSITION"]), mesh.neutral)
    idx = accessor_array(glb, prim["indices"])
    assert doc["accessors"][prim["indices"]]["count"] == 3 * 2304
    np.testing.assert_array_equal(idx.reshape(-1, 3), mesh.faces)
    assert len(prim["targets"]) == 51 == len(doc["meshes"][0]["weights"])
    assert doc["meshes"][0]["extras"]["targetNames"] == list(mesh.names)
    k = mesh.names.index("jawOpen")
    jaw = doc["accessors"][prim["targets"][k]["POSITION"]]
    np.testing.assert_allclose(jaw["min"], mesh.deltas[k].min(axis=0))
    np.testing.assert_allclose(jaw["max"], mesh.deltas[k].max(axis=0))
    np.testing.assert_array_equal(accessor_array(glb, prim["targets"][k]["POSITION"]), mesh.deltas[k])
    (anim,) = doc["animations"]
    assert anim["channels"] == [{"sampler": 0, "target": {"node": 0, "path": "weights"}}]
    sampler = anim["samplers"][0]
    assert sampler["interpolation"] == "LINEAR"
    times = accessor_array(glb, sampler["input"])
    np.testing.assert_allclose(times, np.arange(7) / 30.0, rtol=1e-6)
    assert doc["accessors"][sampler["input"]]["max"] == [pytest.approx(6 / 30)]
    out = accessor_array(glb, sampler["output"])
    assert out.shape == (7 * 51,)
    np.testing.assert_array_equal(out.reshape(7, 51), weights)
    assert doc["nodes"][0] == {"name": "take", "mesh": 0}


def test_trimesh_loads_the_glb(glb_path: Path, mesh: BlendshapeMesh) -> None:
    scene = trimesh.load(glb_path)
    (geom,) = scene.geometry.values()
    assert geom.vertices.shape == (1220, 3) and geom.faces.shape == (2304, 3)
    np.testing.assert_allclose(geom.vertices, mesh.neutral, atol=1e-7)


def test_read_glb_refuses_other_files_and_unknown_versions(tmp_path: Path, glb_path: Path) -> None:
    bad = tmp_path / "x.glb"
    bad.write_bytes(b"not a glb at all, really")
    with pytest.raises(FormatError, match="glTF"):
        read_glb(bad)
    data = glb_path.read_bytes()
    bad.write_bytes(data[:-4])
    with pytest.raises(FormatError, match="header says"):
        read_glb(bad)
    json_len = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20 : 20 + json_len])
    doc["asset"]["extras"]["version"] = 99
    text = json.dumps(doc).encode()
    text += b" " * ((-len(text)) % 4)
    rest = data[20 + json_len :]
    bad.write_bytes(
        struct.pack("<4sII", b"glTF", 2, 20 + len(text) + len(rest))
        + struct.pack("<I4s", len(text), b"JSON")
        + text
        + rest
    )
    with pytest.raises(SchemaVersionError, match="99"):
        read_glb(bad)


def test_write_glb_checks_shapes(tmp_path: Path, mesh: BlendshapeMesh) -> None:
    with pytest.raises(ValueError):
        write_glb(
            tmp_path / "a.glb", mesh.neutral, mesh.faces, mesh.deltas, mesh.names, np.zeros((3, 5), np.float32), 30
        )
    assert not (tmp_path / "a.glb").exists()


def test_obj_sequence_frames_share_faces(tmp_path: Path, mesh: BlendshapeMesh) -> None:
    w = np.array([[0.0], [1.0], [0.5]], np.float32)
    verts = mesh.apply(w, ["jawOpen"])
    files = write_obj_sequence(tmp_path / "seq", verts, mesh.faces, fps=30)
    assert (
        [f.name for f in files]
        == [frame_name(i) for i in range(3)]
        == sorted(p.name for p in (tmp_path / "seq").iterdir())
    )
    assert files[1].read_text().startswith("# facts.obj-sequence 1\n# frame 1 of 3, time 0.033333 s")
    for f, v in zip(files, verts):
        m = trimesh.load(f, force="mesh", process=False, maintain_order=True)
        np.testing.assert_allclose(m.vertices, v, atol=1e-6)
        np.testing.assert_array_equal(m.faces, mesh.faces)
    with pytest.raises(FactsError, match="already exists"):
        write_obj_sequence(tmp_path / "seq", verts, mesh.faces, fps=30)
    write_obj_sequence(tmp_path / "seq", verts[:1], mesh.faces, fps=30, overwrite=True)
    assert len(list((tmp_path / "seq").iterdir())) == 1
