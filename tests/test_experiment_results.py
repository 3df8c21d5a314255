"""Experiment scripts' results files: a run adds its part to what earlier runs wrote, under a lock."""

from __future__ import annotations

import json
import threading

import pytest

from facts.devkit.cli_runs import merged_results


def _add(rows: list[dict]):
    def merge(old: dict | None) -> dict:
        ran = {r["seed"] for r in rows}
        return {"rows": [r for r in (old or {}).get("rows", []) if r["seed"] not in ran] + rows}
    return merge


def test_runs_of_other_seeds_keep_each_others_rows_and_a_rerun_replaces_its_own(tmp_path) -> None:
    path = tmp_path / "out" / "results-x.json"
    merged_results(path, _add([{"seed": 0, "v": 1}]))
    merged_results(path, _add([{"seed": 1, "v": 2}]))
    merged_results(path, _add([{"seed": 0, "v": 3}]))
    assert sorted((r["seed"], r["v"]) for r in json.loads(path.read_text())["rows"]) == [(0, 3), (1, 2)]


def test_runs_that_finish_together_both_keep_their_part(tmp_path) -> None:
    path = tmp_path / "results-x.json"
    threads = [threading.Thread(target=merged_results, args=(path, _add([{"seed": s, "v": s}]))) for s in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(r["seed"] for r in json.loads(path.read_text())["rows"]) == list(range(8))


def test_a_merge_that_fails_leaves_the_file_as_it_was(tmp_path) -> None:
    path = tmp_path / "results-x.json"
    merged_results(path, _add([{"seed": 0, "v": 1}]))
    before = path.read_bytes()

    def broken(old: dict | None) -> dict:
        raise ValueError("a row that cannot be merged")
    with pytest.raises(ValueError):
        merged_results(path, broken)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir() if p.suffix == ".json"] == [path.name]
