"""``facts dataset-info``: what a dataset built by ``facts build-dataset`` holds."""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np

NAME = "dataset-info"
HELP = "summarise a dataset: splits, styles, viseme histogram, controls"
DESCRIPTION = """\
Print a dataset's identity (fingerprint, rig, frame rate, window), the duration, takes and
windows of each split, the windows per style label in each split, the takes of each performer
(a manifest's actor, performer, speaker or person column that is no style axis), a histogram
of the most likely viseme per frame (frames with viseme targets only) and each control's
training statistics (mean, std, min, max). --verify also re-hashes every file against meta.json.

example:
  facts dataset-info data/corpus-60 --verify
"""

CHUNK = 1 << 16  # frames per block when scanning the memory-mapped visemes


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="dataset directory")
    p.add_argument("--verify", action="store_true", help="check every file's SHA-256 against meta.json")


def _duration(seconds: float) -> str:
    m, s = divmod(seconds, 60.0)
    return f"{int(m)}:{s:04.1f}"


def describe(store) -> list[str]:
    """The report's lines."""
    from facts.datasets.split import SPLITS
    from facts.datasets.styles import describe_layout
    from facts.phonemes.visemes import N_VISEMES, VISEMES

    m = store.meta
    lines = [
        f"dataset: {store.path}  (schema {m['schema']} v{m['version']}, built by facts {m.get('facts_version', '?')})",
        f"fingerprint: {store.fingerprint}",
        f"rig: {store.rig}  controls: {len(store.control_names)}  fps: {store.fps:g}  "
        f"window: {store.window}  stride: {store.stride}",
        f"style code ({store.n_style_codes} wide):",
    ]
    lines += [f"  {line}" for line in describe_layout(store.style_axes)]
    lines.append("splits:")
    for split in SPLITS:
        c = store.splits[split]
        if not c["takes"]:
            continue
        lines.append(
            f"  {split}: {c['takes']} takes  {_duration(c['seconds'])}  {c['frames']} frames  {c['windows']} windows"
        )
        styles = store.window_styles(split)
        take_rows = store.takes.in_split(split)
        lengths = store.takes.length[take_rows]
        for a, (axis, labels) in enumerate(store.style_axes):
            windows = np.bincount(styles[:, a], minlength=len(labels)) if len(styles) else np.zeros(len(labels), int)
            of_take = store.takes.styles[take_rows, a]
            takes = np.bincount(of_take, minlength=len(labels))
            frames = np.bincount(of_take, weights=lengths, minlength=len(labels))
            lines.append(f"    {axis}:")
            for lab, w, t, f in zip(labels, windows, takes, frames):
                lines.append(f"      {lab:<12} {_duration(f / store.fps):>8}  {t:4d} takes  {w:7d} windows")
    if store.takes.performer:
        counts = Counter(store.takes.performer)
        lines.append("performers (the manifest's performer column): "
                     + ", ".join(f"{who} {n} takes" for who, n in sorted(counts.items(), key=lambda kv: str(kv[0]))))
    has = store.takes.frame_has_visemes()
    hist = np.zeros(N_VISEMES, np.int64)
    for i in range(0, len(has), CHUNK):
        block = np.asarray(store.visemes[i : i + CHUNK])[has[i : i + CHUNK]]
        hist += np.bincount(block.argmax(axis=1), minlength=N_VISEMES) if len(block) else 0
    n_vis = int(has.sum())
    lines.append(f"visemes: {int(store.takes.has_visemes.sum())}/{len(store.takes)} takes, {n_vis} frames with targets")
    if n_vis:
        lines.append("  " + "  ".join(f"{v} {100 * c / n_vis:.1f}%" for v, c in zip(VISEMES, hist)))
    skipped = m.get("skipped", [])
    if skipped:
        lines.append(
            f"left out: {len(skipped)} take(s): " + ", ".join(f"{s['take']} ({s['frames']} frames)" for s in skipped)
        )
    lines.append("controls (train statistics, raw units):")
    width = max(len(n) for n in store.control_names)
    lines.append(f"  {'name':<{width}}  {'mean':>9} {'std':>9} {'min':>9} {'max':>9}")
    for i, name in enumerate(store.control_names):
        lines.append(
            f"  {name:<{width}}  {store.mean[i]:9.4f} {store.std[i]:9.4f} {store.min[i]:9.4f} {store.max[i]:9.4f}"
        )
    return lines


def run(args: argparse.Namespace) -> int:
    from facts.datasets.store import open_dataset

    store = open_dataset(args.dataset, verify=args.verify)
    print("\n".join(describe(store)))
    if args.verify:
        print("verified: every file matches its hash in meta.json")
    return 0
