"""Atomic writes: complete under the final name or absent; bad destinations are FactsErrors."""

from __future__ import annotations

from pathlib import Path

import pytest

from facts.toolkit.atomic import atomic_dir, atomic_file
from facts.toolkit.errors import FactsError


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp-" in p.name)


def test_file_appears_only_on_success(tmp_path: Path) -> None:
    dest = tmp_path / "sub" / "out.npz"
    with atomic_file(dest) as tmp:
        assert tmp.suffix == ".npz" and tmp.parent == dest.parent
        tmp.write_text("new")
    assert dest.read_text() == "new"
    with pytest.raises(RuntimeError), atomic_file(dest) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert dest.read_text() == "new" and _leftovers(dest.parent) == []
    with pytest.raises(FactsError, match="nothing was written"), atomic_file(tmp_path / "empty.txt"):
        pass
    assert not (tmp_path / "empty.txt").exists()


def test_file_refuses_a_folder_and_a_file_in_its_path(tmp_path: Path) -> None:
    (tmp_path / "taken.npz").mkdir()
    with pytest.raises(FactsError, match=r"taken.npz: is a folder, not a file"), atomic_file(tmp_path / "taken.npz"):
        pass
    (tmp_path / "plain").write_text("keep")
    with pytest.raises(FactsError, match="a file stands where a folder"), atomic_file(tmp_path / "plain" / "x.csv"):
        pass
    assert (tmp_path / "plain").read_text() == "keep"


def test_dir_replaces_only_with_overwrite(tmp_path: Path) -> None:
    dest = tmp_path / "ds"
    with atomic_dir(dest) as tmp:
        (tmp / "a").write_text("1")
    with pytest.raises(FactsError, match="already exists"), atomic_dir(dest):
        pass
    with pytest.raises(RuntimeError), atomic_dir(dest, overwrite=True) as tmp:
        (tmp / "b").write_text("2")
        raise RuntimeError("interrupted")
    assert sorted(p.name for p in dest.iterdir()) == ["a"]
    with atomic_dir(dest, overwrite=True) as tmp:
        (tmp / "b").write_text("2")
    assert sorted(p.name for p in dest.iterdir()) == ["b"] and _leftovers(tmp_path) == []


def test_dir_never_replaces_a_file(tmp_path: Path) -> None:
    manifest = tmp_path / "manifest.csv"
    manifest.write_text("take,animation\n")
    with pytest.raises(FactsError, match="is a file, not a folder"), atomic_dir(manifest, overwrite=True):
        pass
    assert manifest.read_text() == "take,animation\n" and _leftovers(tmp_path) == []
