"""A tiny on-disk corpus for the dataset tests (clips, aligned files, manifest), and its checks.

Other ``test_dataset_*`` files import :func:`write_corpus` and :func:`rig_controls` from here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from facts.phonemes.aligned import AlignedTake, write_aligned
from facts.phonemes.visemes import N_VISEMES
from facts.toolkit.clip import Clip
from facts.toolkit.formats import write_clip
from facts.toolkit.manifest import read_manifest, write_manifest
from facts.toolkit.rigs import get_rig

TOKENS = ("<pad>", "a", "b", "m")


def rig_controls() -> tuple[str, ...]:
    """The ARKit profile's controls (what a take must carry to build with ``--rig arkit``)."""
    return tuple(get_rig("arkit").controls)


def take_values(rng: np.random.Generator, frames: int, n: int) -> np.ndarray:
    """Smooth-ish curves in [0, 1], different per control."""
    t = np.arange(frames)[:, None] / 30.0
    phase = rng.uniform(0, 6.28, n)
    speed = rng.uniform(0.5, 3.0, n)
    return (
        (0.5 + 0.4 * np.sin(t * speed + phase) + 0.05 * rng.standard_normal((frames, n))).clip(0, 1).astype(np.float32)
    )


def aligned_for(rng: np.random.Generator, frames: int, fps: float) -> AlignedTake:
    """Random but valid per-frame phoneme/viseme probabilities."""
    logits = rng.standard_normal((frames, N_VISEMES)) * 2
    probs = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    lp = np.log(np.full((frames, len(TOKENS)), 1.0 / len(TOKENS)))
    return AlignedTake(lp, probs, np.arange(frames) / fps, fps, TOKENS, "test")


def write_corpus(folder: Path, takes: list[dict], names: tuple[str, ...] | None = None, seed: int = 0) -> Path:
    """Write clips (``.npz``), aligned files and a manifest; return the manifest path.

    Each take dict has ``take`` and style columns, plus optional ``frames`` (default 90),
    ``fps`` (default 60), ``aligned`` (default True; or an int frame count for a mismatch),
    ``sentence``, ``split``, ``values`` (explicit array) and ``aligned_fps``.
    """
    rng = np.random.default_rng(seed)
    names = names or rig_controls()
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for spec in takes:
        spec = dict(spec)
        frames = spec.pop("frames", 90)
        fps = spec.pop("fps", 60.0)
        aligned = spec.pop("aligned", True)
        aligned_fps = spec.pop("aligned_fps", fps)
        values = spec.pop("values", None)
        if values is None:
            values = take_values(rng, frames, len(names))
        take = spec["take"]
        anim = folder / f"{take}.npz"
        write_clip(Clip(values, names, fps), anim)
        row = {"take": take, "animation": anim.name, **spec}
        if aligned is not False:
            n_aligned = frames if aligned is True else int(aligned)
            write_aligned(folder / f"{take}.aligned.npz", aligned_for(rng, n_aligned, aligned_fps))
            row["aligned"] = f"{take}.aligned.npz"
        rows.append(row)
    return write_manifest(folder / "manifest.csv", rows)


def standard_takes(n_per_style: int = 4, emotions=("happy", "neutral", "sad"), frames: int = 90) -> list[dict]:
    """Takes over emotions x 2 actors, each with a sentence id."""
    out = []
    for e in emotions:
        for a in ("a1", "a2"):
            for k in range(n_per_style):
                out.append(
                    {"take": f"{e}-{a}-{k}", "emotion": e, "actor": a, "sentence": f"s{k}", "frames": frames + 7 * k}
                )
    return out


def test_corpus_reads_back(tmp_path: Path) -> None:
    path = write_corpus(tmp_path, standard_takes(2))
    m = read_manifest(path)
    assert len(m) == 12
    assert m.style_axes == ("emotion", "actor")
    assert all(r.aligned is not None and r.aligned.exists() and r.animation.exists() for r in m.rows)
