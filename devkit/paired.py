"""Measurements on a synthetic paired corpus (``facts synth``: every sentence in every style).

- :func:`transfers`: every (take, changed axis, target label) of a split with its true partner
  take, frame-matched through the stored warps;
- :func:`ideal_transfer`: the corpus's renderer run for the target style with the source take's
  motion plan, a perfect transfer that keeps the performance's events;
- :func:`control_groups` and :func:`error_table`: paired errors per changed axis and per control
  group (mouth = jaw + lips + tongue, eyes, brows, the rest);
- :func:`viseme_invariance`: how alike a viseme classifier V reads the paired takes of two styles.

Raises what the dataset, checkpoint and corpus readers raise.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from facts.datasets.store import open_dataset
from facts.evaluation.baselines import StyleStats
from facts.evaluation.paired import Pairs
from facts.synth.animate import CONTROL_NAMES
from facts.synth.corpus import rerender_take
from facts.toolkit.rigs import classify_control
from facts.train.checkpoint import build_model, load_checkpoint

GROUP_OF = {"jaw": "mouth", "lips": "mouth", "tongue": "mouth", "eyes": "eyes", "brows": "brows"}


def transfers(store: Any, pairs: Pairs, split: str) -> list[dict[str, Any]]:
    """Every (take, changed axis, target label) of ``split`` that has a true partner take."""
    takes = store.takes
    sizes = [len(labels) for _, labels in store.style_axes]
    out = []
    for r in takes.in_split(split):
        src = np.asarray(takes.styles[r], np.int64)
        lo, n = int(takes.offset[r]), int(takes.length[r])
        x = np.asarray(store.frames[lo : lo + n], np.float32)
        for a, size in enumerate(sizes):
            for j in range(size):
                if j == src[a]:
                    continue
                tgt = src.copy()
                tgt[a] = j
                p = pairs.partner(int(r), tgt)
                idx = pairs.frames(int(r), p) if p is not None else None
                if idx is None:
                    continue
                plo = int(takes.offset[p])
                out.append({"axis": a, "src": src, "tgt": tgt, "x": x, "idx": idx,
                            "src_take": takes.take[r], "tgt_take": takes.take[p],
                            "truth": np.asarray(store.frames[plo + idx], np.float32)})
    return out


def ideal_transfer(corpus: Path, store: Any, stats: StyleStats) -> Callable[[dict[str, Any]], np.ndarray]:
    """The ideal output of a :func:`transfers` item: the corpus renderer run for the target style with
    the source take's motion plan (:func:`facts.synth.corpus.rerender_take`), clipped like the baselines."""
    cols = [CONTROL_NAMES.index(name) for name in store.control_names]

    def run(it: dict[str, Any]) -> np.ndarray:
        y = rerender_take(corpus, it["tgt_take"], plan_of=it["src_take"])[:, cols][it["idx"]]
        return np.clip(y, stats.low, stats.high).astype(np.float32)

    return run


def control_groups(store: Any) -> dict[str, list[int]]:
    """Column indices per control group (mouth = jaw + lips + tongue, eyes, brows, the rest)."""
    groups: dict[str, list[int]] = {}
    for i, name in enumerate(store.control_names):
        groups.setdefault(GROUP_OF.get(classify_control(name), "rest"), []).append(i)
    return groups


def error_table(items: list[dict[str, Any]], fn: Callable[[dict[str, Any]], np.ndarray], groups: dict[str, list[int]],
                axis_names: list[str]) -> dict[str, dict[str, float]]:
    """``{axis or 'all': {group or 'face': MAE}}`` of ``fn``'s outputs against the truth."""
    sums: dict[tuple[str, str], list[float]] = {}
    for it in items:
        err = np.abs(fn(it).astype(np.float64) - it["truth"])
        n = len(err)
        for axis in ("all", axis_names[it["axis"]]):
            for g, cols in [("face", list(range(err.shape[1])))] + list(groups.items()):
                acc = sums.setdefault((axis, g), [0.0, 0])
                acc[0] += float(err[:, cols].mean(1).sum())
                acc[1] += n
    out: dict[str, dict[str, float]] = {}
    for (axis, g), (total, n) in sums.items():
        out.setdefault(axis, {})[g] = total / n
    return out


def _frames_from_change(labels: np.ndarray) -> np.ndarray:
    """Per frame, how many frames it is from the nearest change of ``labels`` (a frame next to a
    change: 0.5); infinite in a take without one."""
    changes = np.flatnonzero(np.diff(labels) != 0) + 0.5
    if not len(changes):
        return np.full(len(labels), np.inf)
    return np.abs(np.arange(len(labels))[:, None] - changes[None]).min(axis=1)


def viseme_invariance(data: Path, viseme_ckpt: Path, split: str = "val") -> dict[str, float]:
    """Agreement of V's top viseme on the paired takes of ``split`` (frame-matched by their warps),
    the audio labels' agreement on the same frame pairs, V's frame accuracy, and where V's
    disagreements lie: the share of the frames where V disagrees and the labels agree that are
    within 2 frames of a change of the source take's audio viseme (``v_disagree_near_change``)."""
    store = open_dataset(data)
    pairs = Pairs(store)
    ckpt = load_checkpoint(viseme_ckpt)
    net = build_model(ckpt).eval()
    mean, std = np.asarray(ckpt.data.mean), np.asarray(ckpt.data.std)
    takes = store.takes
    rows = [int(r) for r in takes.in_split(split)]
    top, label = {}, {}
    for r in rows:
        lo, n = int(takes.offset[r]), int(takes.length[r])
        x = (np.asarray(store.frames[lo : lo + n], np.float32) - mean) / std
        with torch.no_grad():
            logits, _ = net(torch.from_numpy(x.astype(np.float32))[None])
        top[r] = logits[0].argmax(-1).numpy()
        label[r] = np.asarray(store.visemes[lo : lo + n]).argmax(-1)
    v_agree, l_agree, near, apart = [], [], 0, 0
    for r in rows:
        from_change = _frames_from_change(label[r])
        for o in rows:
            if o == r or takes.pair_group[o] != takes.pair_group[r] or not takes.pair_group[r]:
                continue
            f = pairs.frames(r, o)
            if f is not None:
                v_agree.append(float((top[r] == top[o][f]).mean()))
                l_agree.append(float((label[r] == label[o][f]).mean()))
                differ = (top[r] != top[o][f]) & (label[r] == label[o][f])
                near += int((differ & (from_change <= 2)).sum())
                apart += int((differ & (from_change > 2)).sum())
    acc = [float((top[r] == label[r]).mean()) for r in rows]
    return {"v_pair_agreement": float(np.mean(v_agree)) if v_agree else float("nan"),
            "label_pair_agreement": float(np.mean(l_agree)) if l_agree else float("nan"),
            "v_frame_acc": float(np.mean(acc)),
            "v_disagree_near_change": near / (near + apart) if near + apart else float("nan")}
