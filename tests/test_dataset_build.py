"""Building a dataset from a manifest: content, statistics, splits, windows and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_dataset_corpus import rig_controls, standard_takes, write_corpus

from facts.datasets.build import BuildOptions, build_dataset
from facts.datasets.store import open_dataset
from facts.phonemes.aligned import read_aligned
from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.formats import read_clip
from facts.toolkit.manifest import read_manifest

OPTS = BuildOptions(rig="arkit", val=0.25, seed=3)


def build(tmp_path: Path, takes: list[dict], options: BuildOptions = OPTS, **kw):
    manifest = write_corpus(tmp_path / "corpus", takes, **kw)
    return manifest, build_dataset(manifest, tmp_path / "ds", options)


def leftovers(tmp_path: Path) -> list[str]:
    return [p.name for p in tmp_path.iterdir() if p.name != "corpus"]


def test_build_stores_takes_stats_and_windows(tmp_path: Path) -> None:
    manifest, report = build(tmp_path, standard_takes(4))
    store = open_dataset(report.path, verify=True)
    m = read_manifest(manifest)
    assert store.control_names == rig_controls()
    assert store.rig == "arkit" and store.fps == 60 and store.window == 30 and store.stride == 1
    assert store.style_axes == [("emotion", ("happy", "neutral", "sad")), ("actor", ("a1", "a2"))]
    assert store.n_style_codes == 5
    # Frames are the source values in manifest order, untouched (same rate).
    row = m.rows[5]
    k = store.takes.index(row.take)
    off, n = int(store.takes.offset[k]), int(store.takes.length[k])
    np.testing.assert_array_equal(store.frames[off : off + n], read_clip(row.animation).values)
    np.testing.assert_allclose(store.visemes[off : off + n], read_aligned(row.aligned).viseme_probs, atol=1e-6)
    # Statistics come from the training split only.
    train = np.concatenate(
        [
            store.frames[o : o + n]
            for o, n, s in zip(store.takes.offset, store.takes.length, store.takes.split)
            if s == "train"
        ]
    )
    np.testing.assert_allclose(store.mean, train.mean(0), atol=1e-5)
    np.testing.assert_allclose(store.std, np.maximum(train.std(0), 1e-3), rtol=1e-4)
    np.testing.assert_array_equal(store.min, train.min(0))
    np.testing.assert_array_equal(store.max, train.max(0))
    assert set(store.takes.split) == {"train", "val"}
    # Every window lies inside one take of its own split.
    for split in ("train", "val"):
        starts = store.window_starts(split)
        takes = store.window_takes(split)
        assert (
            len(starts)
            == store.splits[split]["windows"]
            == sum(int(store.takes.length[i]) - 29 for i in store.takes.in_split(split))
        )
        assert all(store.takes.split[t] == split for t in takes)
        assert np.all(starts >= store.takes.offset[takes])
        assert np.all(starts + 30 <= store.takes.offset[takes] + store.takes.length[takes])
        np.testing.assert_array_equal(store.window_styles(split), store.takes.styles[takes])
    assert store.meta["build"]["val"] == 0.25
    assert {s["take"] for s in store.meta["sources"]} == {r.take for r in m.rows}


def test_split_is_by_take_and_stratified(tmp_path: Path) -> None:
    _, report = build(tmp_path, standard_takes(4))
    store = open_dataset(report.path)
    val = store.takes.in_split("val")
    assert len(val) == 6  # 24 takes * 0.25
    # One val take per (emotion, actor) stratum of four.
    assert sorted(map(tuple, store.takes.styles[val].tolist())) == [(e, a) for e in range(3) for a in range(2)]


def test_fingerprint_is_deterministic_and_content_dependent(tmp_path: Path) -> None:
    manifest, report = build(tmp_path, standard_takes(2))
    again = build_dataset(manifest, tmp_path / "ds2", OPTS)
    assert again.meta["fingerprint"] == report.meta["fingerprint"]
    other = build_dataset(manifest, tmp_path / "ds3", BuildOptions(rig="arkit", val=0.25, seed=4))
    assert other.meta["fingerprint"] != report.meta["fingerprint"]


def test_existing_output_needs_force(tmp_path: Path) -> None:
    manifest, report = build(tmp_path, standard_takes(2))
    with pytest.raises(FactsError, match="already exists"):
        build_dataset(manifest, report.path, OPTS)
    build_dataset(manifest, report.path, BuildOptions(rig="arkit", val=0.25, stride=2), force=True)
    assert open_dataset(report.path).stride == 2


def test_short_takes_are_reported_and_left_out(tmp_path: Path) -> None:
    takes = standard_takes(2)
    takes[0]["frames"] = 20
    warnings = []
    manifest = write_corpus(tmp_path / "corpus", takes)
    report = build_dataset(manifest, tmp_path / "ds", OPTS, on_warning=warnings.append)
    assert [s.take for s in report.skipped] == [takes[0]["take"]]
    assert any("shorter than the 30-frame window" in w for w in warnings)
    store = open_dataset(report.path)
    assert takes[0]["take"] not in store.takes.take and len(store.takes) == 11


def test_resampling_keeps_visemes_aligned(tmp_path: Path) -> None:
    takes = [dict(t, fps=30.0, frames=45) for t in standard_takes(2)]
    _, report = build(tmp_path, takes)
    store = open_dataset(report.path)
    lengths = store.takes.length
    assert np.all(lengths >= 88) and np.all(lengths <= 90)  # 1.5 s at 60 fps
    rows = np.asarray(store.visemes)
    np.testing.assert_allclose(rows.sum(1), 1.0, atol=1e-5)


def test_takes_without_aligned_files_get_zero_visemes(tmp_path: Path) -> None:
    takes = standard_takes(2)
    takes[3]["aligned"] = False
    _, report = build(tmp_path, takes)
    store = open_dataset(report.path)
    k = store.takes.index(takes[3]["take"])
    assert not store.takes.has_visemes[k] and store.takes.has_visemes.sum() == 11
    off, n = store.takes.offset[k], store.takes.length[k]
    assert not np.asarray(store.visemes[off : off + n]).any()


def test_styles_option_picks_axes(tmp_path: Path) -> None:
    _, report = build(tmp_path, standard_takes(2), BuildOptions(rig="arkit", styles=("actor",)))
    store = open_dataset(report.path)
    assert store.style_axes == [("actor", ("a1", "a2"))] and store.takes.styles.shape == (12, 1)


def test_manifest_split_column_and_holdout_sentences(tmp_path: Path) -> None:
    takes = standard_takes(3)
    takes[0]["split"] = "test"
    _, report = build(tmp_path, takes, BuildOptions(rig="arkit", holdout_sentences=1, seed=1))
    store = open_dataset(report.path)
    held = {store.takes.sentence[i] for i in store.takes.in_split("val")}
    assert len(held) == 1
    for i in range(len(store.takes)):
        if store.takes.take[i] == takes[0]["take"]:
            assert store.takes.split[i] == "test"
        else:
            assert (store.takes.split[i] == "val") == (store.takes.sentence[i] in held)


def test_fill_missing_uses_the_neutral_value(tmp_path: Path) -> None:
    names = rig_controls()[1:]
    with pytest.raises(FormatError, match=rf"line 3, column 'animation': take 'happy-a1-0'.*{rig_controls()[0]}"):
        build(tmp_path, standard_takes(2), names=names)
    assert leftovers(tmp_path) == []
    _, report = build(tmp_path, standard_takes(2), BuildOptions(rig="arkit", fill_missing=True), names=names)
    store = open_dataset(report.path)
    assert store.control_names == rig_controls()
    assert np.unique(np.asarray(store.frames[:, 0])).size == 1


# --- bad input: a clear error naming the manifest line, and nothing written ---------------


def test_missing_animation_file(tmp_path: Path) -> None:
    manifest = write_corpus(tmp_path / "corpus", standard_takes(2))
    take = read_manifest(manifest).rows[4]
    take.animation.unlink()
    with pytest.raises(FormatError, match=rf"line {take.line}, column 'animation': take '{take.take}': no such file"):
        build_dataset(manifest, tmp_path / "ds", OPTS)
    assert leftovers(tmp_path) == []


def test_missing_aligned_file(tmp_path: Path) -> None:
    manifest = write_corpus(tmp_path / "corpus", standard_takes(2))
    take = read_manifest(manifest).rows[7]
    take.aligned.unlink()
    with pytest.raises(FormatError, match=rf"line {take.line}, column 'aligned'.*no such file"):
        build_dataset(manifest, tmp_path / "ds", OPTS)


def test_nan_in_a_take(tmp_path: Path) -> None:
    manifest = write_corpus(tmp_path / "corpus", standard_takes(2))
    row = read_manifest(manifest).rows[9]
    names = rig_controls()
    values = np.full((60, len(names)), 0.5).astype(str)
    values[17, 3] = "nan"
    lines = ["time," + ",".join(names)] + [f"{i / 60:.9f}," + ",".join(v) for i, v in enumerate(values)]
    bad = row.animation.with_suffix(".csv")
    bad.write_text("\n".join(lines) + "\n")
    text = manifest.read_text().replace(row.animation.name, bad.name)
    manifest.write_text(text)
    with pytest.raises(FormatError) as info:
        build_dataset(manifest, tmp_path / "ds", OPTS)
    message = str(info.value)
    assert (
        f"line {row.line}" in message and "NaN" in message and f"{bad.name}: line 19" in message and names[3] in message
    )  # frame 17 after the header
    assert leftovers(tmp_path) == []


def test_aligned_frame_count_mismatch(tmp_path: Path) -> None:
    takes = standard_takes(2)
    takes[2]["aligned"] = takes[2]["frames"] - 1
    manifest = write_corpus(tmp_path / "corpus", takes)
    row = read_manifest(manifest).rows[2]
    with pytest.raises(
        FormatError,
        match=rf"line {row.line}, column 'aligned'.*{takes[2]['frames'] - 1} frames "
        rf"but the animation {takes[2]['frames']}",
    ):
        build_dataset(manifest, tmp_path / "ds", OPTS)
    assert leftovers(tmp_path) == []


def test_aligned_rate_mismatch(tmp_path: Path) -> None:
    takes = standard_takes(2)
    takes[1]["aligned_fps"] = 30.0
    manifest = write_corpus(tmp_path / "corpus", takes)
    with pytest.raises(FormatError, match="aligned file is at 30 fps but the animation at 60 fps"):
        build_dataset(manifest, tmp_path / "ds", OPTS)


def test_single_style_value_on_an_axis(tmp_path: Path) -> None:
    takes = [dict(t, actor="a1") for t in standard_takes(2)]
    manifest = write_corpus(tmp_path / "corpus", takes)
    with pytest.raises(FactsError, match="'actor' has the single label 'a1'.*--styles emotion"):
        build_dataset(manifest, tmp_path / "ds", OPTS)
    assert leftovers(tmp_path) == []
    build_dataset(manifest, tmp_path / "ds", BuildOptions(rig="arkit", styles=("emotion",)))


def test_case_typo_in_a_style_label(tmp_path: Path) -> None:
    takes = standard_takes(2)
    takes[5]["emotion"] = "Happy"
    manifest = write_corpus(tmp_path / "corpus", takes)
    row = read_manifest(manifest).rows[5]
    with pytest.raises(
        FormatError,
        match=rf"line {row.line}, column 'emotion': emotion label 'Happy' differs from 'happy'"
        r".*known labels: Happy, happy, neutral, sad",
    ):
        build_dataset(manifest, tmp_path / "ds", OPTS)


def test_label_vocabulary_from_the_command_line(tmp_path: Path) -> None:
    takes = standard_takes(2)
    takes[4]["emotion"] = "hapy"
    manifest = write_corpus(tmp_path / "corpus", takes)
    row = read_manifest(manifest).rows[4]
    labels = {"emotion": ("happy", "neutral", "sad", "angry")}
    with pytest.raises(
        FormatError,
        match=rf"line {row.line}, column 'emotion': emotion label 'hapy' "
        r"is not in --labels \(angry, happy, neutral, sad\)",
    ):
        build_dataset(manifest, tmp_path / "ds", BuildOptions(rig="arkit", labels=labels))


def test_sample_live_link_face_take_builds(tmp_path: Path, samples: Path) -> None:
    from facts.toolkit.manifest import write_manifest

    src = samples / "livelinkface"
    rows = [
        {"take": "s07", "animation": str(src / "S07-001.csv"), "emotion": "neutral"},
        {"take": "rom", "animation": str(src / "alex_rom_3.csv"), "emotion": "happy"},
    ]
    manifest = write_manifest(tmp_path / "m.csv", rows)
    report = build_dataset(manifest, tmp_path / "ds", BuildOptions(rig="arkit", val=0.0))
    store = open_dataset(report.path, verify=True)
    assert store.rig == "arkit" and store.splits["train"]["takes"] == 2
    assert json.loads((report.path / "meta.json").read_text())["schema"] == "facts.dataset"


def test_a_label_used_once_is_warned_about(tmp_path: Path) -> None:
    takes = standard_takes(4)
    takes[6]["emotion"] = "hapy"
    warnings = []
    manifest = write_corpus(tmp_path / "corpus", takes)
    build_dataset(manifest, tmp_path / "ds", BuildOptions(rig="arkit", styles=("emotion",)), on_warning=warnings.append)
    assert any(
        "emotion label 'hapy' is used by one take only (a typo of 'happy'?)" in w
        and "known labels: happy, hapy, neutral, sad" in w
        for w in warnings
    )


def test_worker_processes_give_the_same_dataset(tmp_path: Path) -> None:
    manifest, report = build(tmp_path, standard_takes(2))
    parallel = build_dataset(manifest, tmp_path / "ds-jobs", OPTS, jobs=2)
    assert parallel.meta["fingerprint"] == report.meta["fingerprint"]
    row = read_manifest(manifest).rows[6]
    row.aligned.write_bytes(b"not an npz")
    with pytest.raises(
        FormatError,
        match=rf"line {row.line}, column 'aligned': take '{row.take}'"
        r".*not an .npz .zip. file, so not a facts aligned .npz",
    ):
        build_dataset(manifest, tmp_path / "ds-bad", OPTS, jobs=2)
    assert not (tmp_path / "ds-bad").exists()
