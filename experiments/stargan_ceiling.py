"""Development measurement: where a trained StarGAN generator loses to moment matching, and a ceiling.

Works on one seed's folder of ``experiments/recipe.py`` (its ``dataset/`` and a generator
checkpoint) and prints, per changed axis (actor pairs, emotion pairs) and per control group
(mouth = jaw + lips + tongue, eyes, brows, the rest), the paired error (mean absolute error to
the true take of the target style, frame-matched through the stored warps, raw ARKit units) of:

- the unchanged input, the mean shift and moment matching (training-split statistics);
- the generator ``G`` as trained, and its moment-matching path alone (the trunk's ``out(z)``
  removed: ``B s' + exp(A (s' - q)) * (x - B q)``, with ``net.viseme_path`` its viseme map too);
- ``ceiling``: the same generator architecture trained *supervised* on the paired training
  sentences (L1 to the true target take), with ``--ceiling-steps``; real users have no pairs,
  so this is only an upper bound of what the architecture can do on this corpus;
- ``oracle-eyes``: moment matching, except that the eye controls are the true target take's
  (how much of the error is the target's own blinks and gaze, which on actor pairs come from
  another random stream than the input's);
- ``ideal``: the synthetic corpus's renderer run again for the target style with the source
  take's motion plan (its random draws of blinks, glances and brow choices): a perfect
  transfer that keeps the performance's events. On emotion pairs it is the true take (an
  actor's emotions share a plan); on actor pairs its events are independent of the truth's,
  as any unpaired output's must be, so its error there is the floor for a realistic
  generator (needs the seed folder's ``corpus/``);
- ``frame map``: a per-frame MLP trained *supervised* on the paired training sentences (L1 to the
  true target take) from the source take's controls and V's viseme probabilities over
  ``--frame-map-context`` frames either side and the source and target style codes, with
  ``--frame-map-steps``; and each generator with its mouth replaced by the frame map's. An
  upper bound of what a map from these inputs can do (the second row keeps G's realistic eyes
  and brows, which the L1-trained map shrinks);
- ``median blinks``: moment matching with the blink and squint controls held at the target
  style's training median, an unpaired output without blinks: the paired L1 error rewards
  dropping events the input cannot predict (what a supervised L1 model learns, and what an
  adversarial objective, which wants realistic blinks, forbids).

Everything is measured on the held-out sentences (split ``val``), as ``facts evaluate`` does.

    .venv/bin/python experiments/stargan_ceiling.py out/bench-recipe/seed0 \
        --generator out/bench-recipe/seed0/runs/stargan-stargan/final.safetensors [--ceiling-steps 3000] \
        [--frame-map-steps 6000]
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from facts.datasets.store import open_dataset
from facts.datasets.styles import one_hot
from facts.devkit.paired import control_groups, error_table, ideal_transfer, transfers
from facts.evaluation.baselines import StyleStats
from facts.evaluation.paired import Pairs
from facts.train.checkpoint import build_model, load_checkpoint
from facts.train.foreign_classifier import reader_input_map
from facts.train.losses import source_style_loss
from facts.train.networks import Generator, combination_code, split_axes
from facts.train.train_stargan import combination_statistics, label_statistics


def style_medians(store: Any, split: str = "train") -> dict[tuple[int, ...], np.ndarray]:
    """Per style (label tuple) the per-control median of ``split``'s frames."""
    takes = store.takes
    frames: dict[tuple[int, ...], list[np.ndarray]] = {}
    for r in takes.in_split(split):
        lo, n = int(takes.offset[r]), int(takes.length[r])
        key = tuple(int(v) for v in takes.styles[r])
        frames.setdefault(key, []).append(np.asarray(store.frames[lo : lo + n], np.float32))
    return {k: np.median(np.concatenate(v), axis=0) for k, v in frames.items()}


class GeneratorRunner:
    """A generator checkpoint's network run on raw takes (normalised in, raw out, clamped like an export)."""

    def __init__(self, net: Generator, store: Any) -> None:
        self.net = net.eval()
        self.axes = [(n, tuple(labels)) for n, labels in store.style_axes]
        self.mean = torch.as_tensor(store.mean, dtype=torch.float32)
        self.std = torch.as_tensor(store.std, dtype=torch.float32)
        self.lo = torch.as_tensor(store.min, dtype=torch.float32)
        self.hi = torch.as_tensor(store.max, dtype=torch.float32)

    def __call__(self, it: dict[str, Any]) -> np.ndarray:
        with torch.no_grad():
            x = (torch.from_numpy(it["x"])[None] - self.mean) / self.std
            y, _ = self.net(x, one_hot(torch.from_numpy(it["tgt"])[None], self.axes))
            return torch.clamp(y[0] * self.std + self.mean, self.lo, self.hi).numpy()


def without_trunk(net: Generator) -> Generator:
    """A copy of ``net`` whose trunk adds nothing to the output (its ``out`` layer zeroed; ``q`` kept)."""
    bare = copy.deepcopy(net)
    with torch.no_grad():
        bare.out.weight.zero_()
        bare.out.bias.zero_()
    return bare


def data_init_path(
    store: Any, combos: bool = False, net: Generator | None = None
) -> Callable[[dict[str, Any]], np.ndarray]:
    """G's moment-matching path as ``gan.shift_init = "data"`` starts it, with the true source labels for ``q``
    (``combos``: as ``net.style_combos`` has it); with ``net``, that trained network's shift and gain."""
    if net is not None:
        shifts = net.style_shift.weight.detach().numpy().T.astype(np.float64)
        gains = net.style_log_gain.weight.detach().numpy().T.astype(np.float64)
    else:
        stats = combination_statistics if combos else label_statistics
        shifts, gains = (t.numpy().astype(np.float64) for t in stats(store))
    axes = [(n, tuple(labels)) for n, labels in store.style_axes]
    sizes = tuple(len(labels) for _, labels in axes)

    def code(idx: np.ndarray) -> np.ndarray:
        c = one_hot(torch.from_numpy(idx)[None], axes)
        return (combination_code(split_axes(c, sizes)) if combos else c).numpy()[0].astype(np.float64)
    mean, std = np.asarray(store.mean, np.float64), np.asarray(store.std, np.float64)
    lo, hi = np.asarray(store.min, np.float64), np.asarray(store.max, np.float64)

    def run(it: dict[str, Any]) -> np.ndarray:
        s_src, s_tgt = code(it["src"]), code(it["tgt"])
        x = (it["x"] - mean) / std
        gain = np.exp(np.clip((s_tgt - s_src) @ gains, -1.0, 1.0))
        y = s_tgt @ shifts + gain * (x - s_src @ shifts)
        return np.clip(y * std + mean, lo, hi)
    return run


def train_ceiling(store: Any, spec: Any, steps: int, window: int, batch: int, lr: float, seed: int) -> Generator:
    """The generator architecture trained supervised (L1 in raw units) on the training split's pairs."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    items = [it for it in transfers(store, Pairs(store), "train") if len(it["x"]) >= window]
    net = Generator(spec)
    if net.style_to_output:
        shifts, gains = label_statistics(store)
        with torch.no_grad():
            net.style_shift.weight.copy_(shifts.T)
            if net.options.style_scale:
                net.style_log_gain.weight.copy_(gains.T)
    run = GeneratorRunner(net, store)
    axes = run.axes
    opt = torch.optim.Adam(net.parameters(), lr=lr, betas=(0.9, 0.999))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min(1.0, 2.0 * (1.0 - s / steps)))
    net.train()
    t0 = time.perf_counter()
    for step in range(steps):
        picks = rng.integers(0, len(items), batch)
        xs, ys, src, tgt = [], [], [], []
        for i in picks:
            it = items[i]
            t = int(rng.integers(0, len(it["x"]) - window + 1))
            xs.append(it["x"][t : t + window])
            ys.append(it["truth"][t : t + window])
            src.append(it["src"])
            tgt.append(it["tgt"])
        x = (torch.from_numpy(np.stack(xs)) - run.mean) / run.std
        truth = torch.from_numpy(np.stack(ys))
        s_src = torch.from_numpy(np.stack(src))
        y, _, logits = net.forward_with_source(x, one_hot(torch.from_numpy(np.stack(tgt)), axes))
        out = torch.clamp(y * run.std + run.mean, run.lo, run.hi)
        loss = (out - truth).abs().mean()
        if logits is not None:
            loss = loss + 0.01 * source_style_loss(logits, s_src, spec.axis_sizes)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % 500 == 0 or step == steps - 1:
            print(f"  ceiling step {step}/{steps} L1 {loss.item():.4f} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return net.eval()


def train_frame_map(store: Any, items: list[dict[str, Any]], viseme: Path, context: int, steps: int,
                    seed: int) -> Callable[[dict[str, Any]], np.ndarray]:
    """A per-frame MLP (two GELU layers of 512, dropout 0.1) trained with L1 in raw units on
    ``items`` (training-split :func:`transfers`) from the source's normalised controls and V's
    viseme probabilities at each frame and ``context`` frames either side, with the source and
    target style codes; returns it as a method on :func:`transfers` items (clipped like the
    baselines)."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    ckpt = load_checkpoint(viseme)
    reader = build_model(ckpt).eval()
    index, scale, shift = (np.asarray(v) for v in reader_input_map(ckpt, store))
    mean, std = np.asarray(store.mean, np.float32), np.asarray(store.std, np.float32)
    axes = [(n, tuple(labels)) for n, labels in store.style_axes]
    stats = StyleStats.from_store(store)
    probs: dict[str, np.ndarray] = {}

    def features(it: dict[str, Any]) -> np.ndarray:
        x = (it["x"] - mean) / std
        if it["src_take"] not in probs:
            with torch.no_grad():
                logits, _ = reader(torch.from_numpy((x[:, index] * scale + shift).astype(np.float32))[None])
            probs[it["src_take"]] = torch.softmax(logits[0], -1).numpy()
        frame = np.concatenate([x, probs[it["src_take"]]], 1)
        n = len(frame)
        padded = np.pad(frame, ((context, context), (0, 0)), mode="edge")
        codes = np.concatenate([one_hot(it["src"][None], axes)[0], one_hot(it["tgt"][None], axes)[0]])
        return np.concatenate([padded[k : k + n] for k in range(2 * context + 1)]
                              + [np.tile(codes, (n, 1))], 1).astype(np.float32)

    xs = torch.from_numpy(np.concatenate([features(it) for it in items]))
    ys = torch.from_numpy(np.concatenate([(it["truth"] - mean) / std for it in items]).astype(np.float32))
    net = torch.nn.Sequential(torch.nn.Linear(xs.shape[1], 512), torch.nn.GELU(), torch.nn.Dropout(0.1),
                              torch.nn.Linear(512, 512), torch.nn.GELU(), torch.nn.Dropout(0.1),
                              torch.nn.Linear(512, ys.shape[1]))
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min(1.0, 2.0 * (1.0 - s / steps)))
    raw = torch.from_numpy(std)
    t0 = time.perf_counter()
    for step in range(steps):
        pick = torch.from_numpy(rng.integers(0, len(xs), 512))
        loss = ((net(xs[pick]) - ys[pick]).abs() * raw).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % 1000 == 0 or step == steps - 1:
            print(f"  frame map step {step}/{steps} L1 {loss.item():.4f} ({time.perf_counter() - t0:.0f} s)",
                  flush=True)
    net.eval()

    def run(it: dict[str, Any]) -> np.ndarray:
        with torch.no_grad():
            y = net(torch.from_numpy(features(it))).numpy()
        return np.clip(y * std + mean, stats.low, stats.high).astype(np.float32)

    return run


def with_group(base: Callable[[dict[str, Any]], np.ndarray], donor: Callable[[dict[str, Any]], np.ndarray],
               cols: list[int]) -> Callable[[dict[str, Any]], np.ndarray]:
    """``base``'s output with the columns ``cols`` taken from ``donor``'s."""
    def run(it: dict[str, Any]) -> np.ndarray:
        y = np.array(base(it), np.float32)
        y[:, cols] = donor(it)[:, cols]
        return y
    return run


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="a seed folder of experiments/recipe.py (holds dataset/)")
    ap.add_argument("--generator", type=Path, action="append", default=[], help="G checkpoint(s) to diagnose")
    ap.add_argument("--ceiling-steps", type=int, default=3000, help="supervised steps (0: no ceiling)")
    ap.add_argument("--ceiling-hidden", type=int, default=0, help="ceiling's hidden size (0: the first G's)")
    ap.add_argument("--ceiling-blocks", type=int, default=0, help="ceiling's blocks (0: the first G's)")
    ap.add_argument("--ceiling-dropout", type=float, default=-1.0, help="ceiling's dropout (<0: the first G's)")
    ap.add_argument("--frame-map-steps", type=int, default=0, help="supervised frame map's steps (0: none)")
    ap.add_argument("--frame-map-context", type=int, default=4, help="frame map's frames either side")
    ap.add_argument("--viseme", type=Path, help="V for the frame map (default: ROOT/runs/viseme/best.safetensors)")
    ap.add_argument("--window", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="also write the tables here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    store = open_dataset(args.root / "dataset")
    pairs = Pairs(store)
    items = transfers(store, pairs, "val")
    axis_names = [n for n, _ in store.style_axes]
    groups = control_groups(store)
    stats = StyleStats.from_store(store)
    eyes = groups.get("eyes", [])

    def oracle_eyes(it: dict[str, Any]) -> np.ndarray:
        y = stats.moment_match(it["x"], it["src"], it["tgt"]).astype(np.float32)
        y[:, eyes] = it["truth"][:, eyes]
        return y

    blink = [i for i in eyes if any(k in store.control_names[i] for k in ("Blink", "Squint"))]
    medians = style_medians(store)

    def median_blinks(it: dict[str, Any]) -> np.ndarray:
        y = stats.moment_match(it["x"], it["src"], it["tgt"]).astype(np.float32)
        y[:, blink] = medians[tuple(int(v) for v in it["tgt"])][blink]
        return y

    pooled = StyleStats.from_store(store)
    pooled.combo = {}  # each changed axis alone: the moments per label, pooled over the other axis
    init_path = data_init_path(store)
    methods: dict[str, Callable[[dict[str, Any]], np.ndarray]] = {
        "unchanged": lambda it: it["x"],
        "mean shift": lambda it: stats.outputs(it["x"], it["src"], it["tgt"])["mean_shift"],
        "moment matching": lambda it: stats.moment_match(it["x"], it["src"], it["tgt"]),
        "moment matching, per-axis pooled moments": lambda it: pooled.moment_match(it["x"], it["src"], it["tgt"]),
        "G's MM path at its data init, true source": init_path,
        "same with net.style_combos": data_init_path(store, combos=True),
        "oracle-eyes (MM + true eyes)": oracle_eyes,
        "median blinks (MM, blinks and squints at the target's median)": median_blinks,
    }
    corpus = args.root / "corpus"
    if (corpus / "corpus.json").is_file():
        methods["ideal (the target style rendered with the source's motion plan)"] = ideal_transfer(corpus, store,
                                                                                                   stats)
    spec = None
    for path in args.generator:
        ckpt = load_checkpoint(path)
        net = build_model(ckpt)
        spec = spec or net.spec
        label = path.parent.name
        methods[f"G {label}"] = GeneratorRunner(net, store)
        if getattr(net, "style_to_output", False):
            methods[f"G {label} MM path only"] = GeneratorRunner(without_trunk(net), store)
            if net.options.style_scale and getattr(net, "reader", None) is None:
                # (a viseme path's map is not in this re-computation: its path is "MM path only" above)
                methods[f"G {label} MM path, true source"] = data_init_path(store, net.options.style_combos, net)
    if args.ceiling_steps and spec is not None:
        import dataclasses

        c_spec = dataclasses.replace(
            spec, hidden=args.ceiling_hidden or spec.hidden,
            enc_blocks=args.ceiling_blocks or spec.enc_blocks, dec_blocks=args.ceiling_blocks or spec.dec_blocks,
            dropout=spec.dropout if args.ceiling_dropout < 0 else args.ceiling_dropout)
        print(f"ceiling: hidden {c_spec.hidden}, blocks {c_spec.enc_blocks}, dropout {c_spec.dropout}, "
              f"{args.ceiling_steps} steps, window {args.window}", flush=True)
        ceil = train_ceiling(store, c_spec, args.ceiling_steps, args.window, 32, 1e-3, args.seed)
        methods["ceiling (supervised on training pairs)"] = GeneratorRunner(ceil, store)
        methods["ceiling MM path only"] = GeneratorRunner(without_trunk(ceil), store)
    if args.frame_map_steps:
        print(f"frame map: +-{args.frame_map_context} frames, {args.frame_map_steps} steps", flush=True)
        frame_map = train_frame_map(store, transfers(store, pairs, "train"),
                                    args.viseme or args.root / "runs/viseme/best.safetensors",
                                    args.frame_map_context, args.frame_map_steps, args.seed)
        methods["frame map (supervised on training pairs)"] = frame_map
        for name in [n for n in methods if n.startswith("G ") and " MM path" not in n]:
            methods[f"{name} with the frame map's mouth"] = with_group(methods[name], frame_map, groups["mouth"])
    tables = {name: error_table(items, fn, groups, axis_names) for name, fn in methods.items()}
    cols = [(axis, g) for axis in ["all", *axis_names] for g in ["face", "mouth", "eyes", "brows", "rest"]]
    print(f"\n{len(items)} held-out transfers; groups: " + ", ".join(f"{g} {len(c)}" for g, c in groups.items()))
    print("| method | " + " | ".join(f"{a} {g}" for a, g in cols) + " |")
    print("| --- |" + " ---: |" * len(cols))
    mm = tables["moment matching"]
    for name, t in tables.items():
        print(f"| {name} | " + " | ".join(f"{t[a].get(g, float('nan')):.4f}" for a, g in cols) + " |")
    print("\nratio to moment matching (face): " + ", ".join(
        f"{name} {t['all']['face'] / mm['all']['face']:.3f}" for name, t in tables.items()))
    if args.json:
        args.json.write_text(json.dumps(tables, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
