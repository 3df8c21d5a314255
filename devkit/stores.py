"""A random dataset store of any size, for timing what reads one (content does not matter).

:func:`synthetic_store` writes it with the dataset store's own writer. Raises what
:func:`facts.datasets.store.write_store` raises (for example an existing folder).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from facts.datasets.store import FRAMES, VISEME_FILE, NpyAppender, TakeTable, split_counts, write_store
from facts.datasets.window_index import window_starts
from facts.phonemes.visemes import N_VISEMES, VISEMES


def synthetic_store(out: Path, n_controls: int, takes: int = 8, frames: int = 600) -> Path:
    """A random dataset store (content does not matter for timing)."""
    rng = np.random.default_rng(0)
    out.mkdir(parents=True)
    fr, vi = NpyAppender(out / FRAMES, n_controls), NpyAppender(out / VISEME_FILE, N_VISEMES)
    data = rng.random((takes * frames, n_controls), dtype=np.float32)
    fr.append(data)
    vi.append(np.full((takes * frames, N_VISEMES), 1.0 / N_VISEMES, np.float32))
    fr.close()
    vi.close()
    lengths = np.full(takes, frames, np.int64)
    table = TakeTable(
        take=tuple(f"t{k}" for k in range(takes)), offset=np.arange(takes, dtype=np.int64) * frames,
        length=lengths, styles=np.asarray([[k % 3] for k in range(takes)], np.int64),
        split=tuple("val" if k == takes - 1 else "train" for k in range(takes)),
        sentence=(None,) * takes, pair_group=(None,) * takes, has_visemes=np.ones(takes, bool),
    )
    windows = {s: window_starts(table.offset[table.in_split(s)], lengths[table.in_split(s)], 30, 1)[0]
               for s in ("train", "val", "test")}
    meta = {
        "rig": "custom", "control_names": [f"c{i}" for i in range(n_controls)], "fps": 60.0, "window": 30,
        "stride": 1, "frames": int(lengths.sum()), "visemes": list(VISEMES),
        "style_axes": [{"name": "emotion", "labels": ["happy", "neutral", "sad"]}], "n_style_codes": 3,
        "normalisation": {"mean": data.mean(0).tolist(), "std": data.std(0).tolist(),
                          "min": data.min(0).tolist(), "max": data.max(0).tolist()},
        "splits": split_counts(table, windows, 60.0),
    }
    write_store(out, meta, table, windows)
    return out


def emotion_takes(out: Path, takes: list[tuple[str, str, np.ndarray]], held_out: int = 0) -> Path:
    """ARKit-52 takes ``(name, emotion, values [T, 52])`` written as Live Link Face CSVs under
    ``out`` with a manifest (take, animation, emotion, split: the last ``held_out`` in val); the
    manifest's path."""
    from facts.toolkit.arkit import ARKIT_52
    from facts.toolkit.clip import Clip
    from facts.toolkit.formats import write_clip
    from facts.toolkit.manifest import write_manifest

    rows = []
    for k, (name, emotion, values) in enumerate(takes):
        path = write_clip(Clip(np.asarray(values, np.float32), ARKIT_52, 60.0), out / f"{name}.csv")
        rows.append({"take": name, "animation": str(path), "emotion": emotion,
                     "split": "val" if k >= len(takes) - held_out else "train"})
    return write_manifest(out / "manifest.csv", rows)
