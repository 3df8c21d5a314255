"""A manifest's performer column that is not a style axis: the dataset keeps it per take, and the
statistical judges read each take relative to its own performer, as they do with an actor axis."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from facts.cli import main
from facts.datasets.store import open_dataset
from facts.devkit.signals import ar_noise
from facts.evaluation.judging import SplitJudges
from facts.evaluation.runner import held_out_takes

NAMES = ("c0", "c1", "c2", "c3")
# The second performer's resting face sits where the first one's happy face does, on the controls
# the emotion moves: read as they are, neither emotion is where it is for both performers.
FACE = {"p1": np.zeros(4), "p2": np.array([0.0, 0.15, 0.15, 0.0])}
HAPPY = np.array([0.0, 0.1, 0.1, 0.0])


def _write(path: Path, values: np.ndarray) -> None:
    lines = ["time," + ",".join(NAMES)]
    lines += [f"{i / 60:.5f}," + ",".join(f"{v:.6f}" for v in row) for i, row in enumerate(values)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _takes(d: Path, rng: np.random.Generator, tag: str, with_actor: bool) -> list[str]:
    rows = []
    for who, face in FACE.items():
        for emotion in ("neutral", "happy"):
            x = 0.3 + face + HAPPY * (emotion == "happy") + 0.02 * ar_noise(rng, 600, 4, 0.9)
            name = f"{tag}_{who}_{emotion}"
            _write(d / f"{name}.csv", x)
            rows.append(f"{name},{name}.csv,{emotion}" + (f",{who}" if with_actor else ""))
    return rows


def _manifests(d: Path, with_actor: bool) -> tuple[Path, Path]:
    rng = np.random.default_rng(0)
    head = "take,animation,emotion" + (",actor" if with_actor else "")
    train = [row for k in range(2) for row in _takes(d, rng, f"t{k}", with_actor)]
    held = _takes(d, rng, "h", with_actor)
    (d / "train.csv").write_text("\n".join([head, *train]) + "\n", encoding="utf-8")
    (d / "held.csv").write_text("\n".join([head, *held]) + "\n", encoding="utf-8")
    return d / "train.csv", d / "held.csv"


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[bool, tuple[Path, Path]]:
    out = {}
    for with_actor in (True, False):
        d = tmp_path_factory.mktemp("actor" if with_actor else "plain")
        train, held = _manifests(d, with_actor)
        assert main(["build-dataset", str(train), "-o", str(d / "ds"), "--styles", "emotion", "--val", "0"]) == 0
        out[with_actor] = (d / "ds", held)
    return out


def _right(ds: Path, held: Path) -> int:
    """How many of the held-out takes the levels judge names right."""
    store = open_dataset(ds)
    judges = SplitJudges(store)
    right = 0
    for t in held_out_takes(held, store):
        verdict = judges.judge(np.asarray(t.values, np.float64), 0, t.style, t.performer)["levels"]
        right += verdict == int(t.style[0])
    return right


def test_the_dataset_keeps_who_performs_each_take(built) -> None:
    ds, held = built[True]
    store = open_dataset(ds)
    assert [n for n, _ in store.style_axes] == ["emotion"]
    assert {store.takes.performer_of(i) for i in range(len(store.takes))} == {"p1", "p2"}
    assert [t.performer for t in held_out_takes(held, store)] == ["p1", "p1", "p2", "p2"]
    # without the column the take table is as it was (the dataset's fingerprint does not move)
    plain = json.loads((built[False][0] / "takes.json").read_text())
    assert "performer" not in plain and open_dataset(built[False][0]).takes.performer_of(0) is None


def test_the_judges_read_each_take_relative_to_its_own_performer(built) -> None:
    right = _right(*built[True])
    assert right == 4
    assert SplitJudges(open_dataset(built[True][0])).performers
    pooled = _right(*built[False])
    assert pooled < 4  # read as they are, one performer's neutral face passes for the other's happy one
