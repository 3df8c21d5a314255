"""The dataset store on disk: incremental .npy writing, schema versions, damage detection."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_dataset_corpus import standard_takes, write_corpus

from facts.datasets.build import BuildOptions, build_dataset
from facts.datasets.store import META_KEYS, NpyAppender, open_dataset
from facts.toolkit.errors import FactsError, FormatError, SchemaVersionError


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("store")
    manifest = write_corpus(root / "corpus", standard_takes(2))
    return build_dataset(manifest, root / "ds", BuildOptions(rig="arkit", val=0.25)).path


@pytest.fixture()
def copy(built: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(built, tmp_path / "ds"))


def test_npy_appender_grows_in_place(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    blocks = [rng.standard_normal((n, 5)).astype(np.float32) for n in (3, 0, 1000, 7)]
    w = NpyAppender(tmp_path / "a.npy", 5)
    for b in blocks:
        w.append(b)
    w.close()
    back = np.load(tmp_path / "a.npy", mmap_mode="r")
    np.testing.assert_array_equal(back, np.concatenate(blocks))
    assert back.shape == (1010, 5)


def test_meta_is_self_describing(built: Path) -> None:
    meta = json.loads((built / "meta.json").read_text())
    assert meta["schema"] == "facts.dataset" and meta["version"] == 1
    for key in META_KEYS + ("build", "sources"):
        assert key in meta
    assert all(len(s["sha256"]) == 64 for s in meta["sources"])
    store = open_dataset(built)
    assert store.frames.shape == (meta["frames"], len(meta["control_names"]))
    assert store.visemes.shape == (meta["frames"], 16)
    assert store.mean.dtype == np.float32 and store.mean.shape == (len(store.control_names),)


def test_unknown_schema_version_is_refused(copy: Path) -> None:
    meta = json.loads((copy / "meta.json").read_text())
    meta["version"] = 99
    (copy / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(SchemaVersionError, match="facts.dataset schema version 99"):
        open_dataset(copy)


def test_truncated_frames_are_refused(copy: Path) -> None:
    data = (copy / "frames.npy").read_bytes()
    (copy / "frames.npy").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="frames.npy: damaged dataset"):
        open_dataset(copy)


def test_missing_window_index_is_refused(copy: Path) -> None:
    (copy / "windows-train.npy").unlink()
    with pytest.raises(FormatError, match="windows-train.npy: damaged dataset: the file is missing"):
        open_dataset(copy)


def test_bad_take_table_is_refused(copy: Path) -> None:
    takes = json.loads((copy / "takes.json").read_text())
    takes["length"][0] += 1
    (copy / "takes.json").write_text(json.dumps(takes))
    with pytest.raises(FormatError, match="do not tile"):
        open_dataset(copy)


def test_flipped_bytes_fail_verification(copy: Path) -> None:
    raw = bytearray((copy / "visemes.npy").read_bytes())
    raw[-5] ^= 0xFF
    (copy / "visemes.npy").write_bytes(bytes(raw))
    open_dataset(copy, verify=False)  # structurally fine
    with pytest.raises(FormatError, match="visemes.npy: damaged"):
        open_dataset(copy)  # hashes are checked by default


def test_not_a_dataset(tmp_path: Path) -> None:
    with pytest.raises(FactsError, match="no such dataset directory"):
        open_dataset(tmp_path / "nope")
    with pytest.raises(FormatError, match="not a facts dataset"):
        open_dataset(tmp_path)
    (tmp_path / "manifest.csv").write_text("take,animation\n")
    with pytest.raises(FactsError, match="manifest.csv: a file, not a dataset directory"):
        open_dataset(tmp_path / "manifest.csv")


def test_other_window_recomputes_starts(built: Path) -> None:
    store = open_dataset(built)
    with pytest.raises(FactsError, match="unknown split"):
        store.window_starts("dev")
    w10 = store.window_starts("train", 10)
    assert len(w10) == sum(int(store.takes.length[i]) - 9 for i in store.takes.in_split("train"))
    np.testing.assert_array_equal(store.window_starts("train", store.window), store.window_starts("train"))
