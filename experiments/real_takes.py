"""Real takes without audio: emotion transfer of held-out takes, judged, against the baselines.

For each split and seed, through the real CLI:

1. the takes of ``--data`` (a manifest with an ``emotion`` column) are split: for each emotion
   with several takes one take is held out (split ``k`` holds out each emotion's ``k``-th take,
   modulo its count); an emotion with a single take has it cut in time, the last 30% held out
   (split ``k`` odd: the first 30%), written beside the manifest as ``.npz``;
   ``facts build-dataset`` builds the dataset from a manifest whose ``split`` column says so;
2. the viseme classifier V comes from a synthetic ARKit corpus (``facts synth``, ``facts
   align --source textgrid``, ``facts build-dataset``, ``facts train viseme``), built once, or
   from ``--viseme``;
3. the judges E: ``facts train style-classifier`` on the training takes only (final
   checkpoints, so nothing held out chooses them), with seeds other than G's: a small one
   (hidden 48) and a wide one (hidden 128, two blocks, 60-frame windows) for a second opinion;
4. G: ``facts train stargan --config RECIPE viseme_checkpoint=V``; ``facts export-onnx`` of its
   final checkpoint; ``facts transfer`` of every held-out take to every other emotion;
   ``facts evaluate`` of the export on the held-out takes (viseme agreement of V, cycle);
5. the same transfers by the unchanged input, the mean-offset baseline (input + the mean of
   the target emotion's training takes - the source emotion's, clipped to [0, 1]) and
   per-control moment matching (each control's training mean and standard deviation per
   emotion, mapped from source to target, clipped to [0, 1]).

Every transfer is judged by each E (the emotion whose mean softmax over E's windows is highest;
"judged target" is the small judge's, the wide judge's count has a column of its own)
and measured for content against its input with ``facts evaluate``'s functions
(:mod:`facts.evaluation.metrics`): jawOpen correlation (over the transfers whose input's
jawOpen moves), mouth-group correlation (per control that moves), lip closures kept (input
frames with the lips closed on the bundled ARKit face, under 3 mm, that stay closed) and the
jitter ratio (mean absolute second difference, output over input, summed over transfers; and
the same of the squared second difference, which weights spikes as training's jitter does).
Prints one table per run, the sum over runs and the sum per target emotion; writes
``results.json``.

    .venv/bin/python experiments/real_takes.py --data TAKES \\
        [-o out/bench-real] [--recipe recipes/real-emotion.toml] [--splits 0,1] [--seeds 0,1] [--jobs 4]

``TAKES`` is a folder of real takes with a ``manifest.csv`` (take, animation, emotion). A work
folder is reused: finished stages (their outputs exist) are not run again, so a second
call with more seeds only trains what is new; G's runs are keyed by the resolved configuration
(recipe and overrides), so an edited comment trains nothing again; ``--fresh`` starts over.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from facts.evaluation.metrics import closures_kept, jitter_abs, lip_gap_model, mouth_correlation, pearson
from facts.evaluation.models import Classifier
from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
from facts.toolkit.atomic import atomic_file
from facts.toolkit.formats import read_clip, write_clip
from facts.toolkit.manifest import read_manifest, write_manifest
from facts.toolkit.rigs import get_rig, mouth_indices
from facts.train.config import config_to_dict, load_config

HERE = Path(__file__).resolve().parent.parent
RECIPE = HERE / "recipes" / "real-emotion.toml"
# The judges, trained on the training takes only, with seeds other than G's: a small one and a
# wider, deeper one that reads windows twice as long (a second opinion of another make).
_JUDGE_RUN = ["optim.lr=1e-3", "steps=800", "val.every=800", "ckpt.every=800", "log.every=100", "threads=1"]
JUDGES = {
    "small": (1000, ["net.hidden=48", "net.enc_blocks=1", "net.dec_blocks=1", *_JUDGE_RUN]),
    "wide": (2000, ["net.hidden=128", "net.enc_blocks=2", "net.dec_blocks=2", "window=60", *_JUDGE_RUN]),
}
# V on a synthetic ARKit corpus with audio: 3 actors x 4 emotions.
SYNTH = ["--actors", "3", "--emotions", "neutral,happy,sad,angry", "--sentences", "8", "--seed", "0"]
VISEME_TRAIN = ["net.hidden=64", "net.enc_blocks=1", "net.dec_blocks=1", "optim.lr=1e-3", "steps=2000",
          "val.every=1000", "ckpt.every=2000", "log.every=100", "threads=1"]
HELD_OUT_SHARE = 0.3
METHODS = ("model", "unchanged", "mean_offset", "moment_matching")


def facts(args: list[str], log: Path) -> None:
    """Run one facts CLI command, appending its output to ``log``; fail loudly with its tail."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "FACTS_NO_PROGRESS": "1"}
    with open(log, "a", encoding="utf-8") as f:
        f.write("$ facts " + " ".join(args) + "\n")
        f.flush()
        done = subprocess.run([sys.executable, "-m", "facts", *args], stdout=f, stderr=subprocess.STDOUT, env=env,
                              check=False)
    if done.returncode != 0:
        tail = log.read_text(encoding="utf-8").splitlines()[-15:]
        raise SystemExit("facts " + " ".join(args[:2]) + " failed:\n" + "\n".join(tail))


def make_viseme(work: Path, log: Path) -> Path:
    """V from a synthetic ARKit corpus (built once per work folder)."""
    v = work / "viseme" / "runs" / "v" / "final.safetensors"
    if v.is_file():
        return v
    root = work / "viseme"
    if root.exists():
        shutil.rmtree(root)
    root.mkdir(parents=True)
    facts(["synth", "-o", str(root / "corpus"), *SYNTH], log)
    facts(["align", "--manifest", str(root / "corpus" / "manifest.csv"), "--source", "textgrid"], log)
    facts(["build-dataset", str(root / "corpus" / "manifest.csv"), "-o", str(root / "ds"),
           "--holdout-sentences", "1"], log)
    facts(["train", "viseme", "--data", str(root / "ds"), "--run", str(root / "runs" / "v"), "seed=0", *VISEME_TRAIN],
          log)
    return v



def make_split(data: Path, work: Path, k: int) -> tuple[Path, list[dict]]:
    """The manifest of split ``k`` (and the cut pieces of single-take emotions) under ``work``."""
    manifest = read_manifest(data / "manifest.csv" if data.is_dir() else data)
    by_emotion: dict[str, list] = {}
    for row in manifest.rows:
        if "emotion" not in row.styles:
            raise SystemExit(f"{manifest.path}: line {row.line}: no emotion column")
        by_emotion.setdefault(row.styles["emotion"], []).append(row)
    work.mkdir(parents=True, exist_ok=True)
    rows, held = [], []
    for emotion, takes in sorted(by_emotion.items()):
        if len(takes) > 1:
            out = takes[k % len(takes)]
            for row in takes:
                split = "val" if row is out else "train"
                rows.append({"take": row.take, "animation": str(row.animation), "emotion": emotion, "split": split})
                if split == "val":
                    held.append({"take": row.take, "path": str(row.animation), "emotion": emotion})
            continue
        row = takes[0]
        clip = read_clip(row.animation)
        n = clip.n_frames
        cut = round(n * (1 - HELD_OUT_SHARE)) if k % 2 == 0 else round(n * HELD_OUT_SHARE)
        first, second = (slice(0, cut), slice(cut, n))
        train_part, val_part = (first, second) if k % 2 == 0 else (second, first)
        for part, split in ((train_part, "train"), (val_part, "val")):
            name = f"{row.take}-{split}"
            path = work / f"{name}.npz"
            write_clip(clip.replace(values=clip.values[part], extras={}), path)
            rows.append({"take": name, "animation": str(path), "emotion": emotion, "split": split})
            if split == "val":
                held.append({"take": name, "path": str(path), "emotion": emotion})
    path = work / "manifest.csv"
    write_manifest(path, rows)
    return path, held


def arkit_values(path: str | Path) -> np.ndarray:
    """A take's ARKit-52 controls in profile order (the dataset's columns)."""
    return get_rig("arkit").select(read_clip(path)).values


class Baselines:
    """Mean offset and moment matching from the training takes' per-emotion statistics."""

    def __init__(self, store) -> None:
        labels = store.style_axes[0][1]
        takes = store.takes
        frames: dict[str, list[np.ndarray]] = {label: [] for label in labels}
        for row in takes.in_split("train"):
            lo, n = int(takes.offset[row]), int(takes.length[row])
            frames[labels[int(takes.styles[row][0])]].append(np.asarray(store.frames[lo : lo + n], np.float64))
        self.mean = {k: np.concatenate(v).mean(0) for k, v in frames.items()}
        self.std = {k: np.concatenate(v).std(0) for k, v in frames.items()}

    def mean_offset(self, x: np.ndarray, src: str, tgt: str) -> np.ndarray:
        return np.clip(x + self.mean[tgt] - self.mean[src], 0.0, 1.0)

    def moment_matching(self, x: np.ndarray, src: str, tgt: str) -> np.ndarray:
        z = (x - self.mean[src]) / np.maximum(self.std[src], 1e-4)
        return np.clip(z * self.std[tgt] + self.mean[tgt], 0.0, 1.0)


def jitter_squared(x: np.ndarray) -> float:
    """Mean squared second difference over time of ``x [T, N]``: like training's jitter, weighting spikes."""
    return float(np.square(np.diff(x, n=2, axis=0)).mean()) if x.shape[0] >= 3 else 0.0


def content(x: np.ndarray, y: np.ndarray, names: tuple[str, ...], gap) -> dict:
    """Content metrics of output ``y`` against input ``x`` (raw ARKit values), as ``facts evaluate`` has them."""
    shut = closures_kept(gap.gap(x), gap.gap(y))
    return {
        "jaw_corr": pearson(x[:, names.index("jawOpen")], y[:, names.index("jawOpen")]),
        "mouth_corr": mouth_correlation(x, y, mouth_indices("arkit", names)),
        "closed": shut[1],
        "closed_kept": shut[0],
        "jitter": jitter_abs(y),
        "jitter_in": jitter_abs(x),
        "jitter_sq": jitter_squared(y),
        "jitter_sq_in": jitter_squared(x),
    }


def judge(e: Classifier, y: np.ndarray) -> tuple[str, float]:
    """E's emotion for a take (highest mean softmax over its windows) and the share of windows it wins."""
    logits = e.logits(e.windows(y.astype(np.float32)))
    p = np.exp(logits - logits.max(-1, keepdims=True))
    p /= p.sum(-1, keepdims=True)
    labels = e.axes[0][1]
    best = int(p.mean(0).argmax())
    return labels[best], float((p.argmax(-1) == best).mean())


def prepare(data: Path, root: Path, k: int, log: Path) -> tuple[list[dict], Path]:
    """Split ``k``'s held-out takes and its dataset (built once)."""
    manifest, held = make_split(data, root / "takes", k)
    ds = root / "ds"
    if not (ds / "meta.json").is_file():
        facts(["build-dataset", str(manifest), "-o", str(ds), "--rig", "arkit", "--styles", "emotion", "--force"], log)
    return held, ds


def run_one(work: Path, data: Path, k: int, seed: int, recipe: Path, viseme: Path, extra: list[str], log: Path) -> dict:
    """One split and seed: build, train E and G, export, transfer, evaluate, judge."""
    from facts.datasets.store import open_dataset

    root = work / f"split{k}"
    held, ds = prepare(data, root, k, log)
    e_runs = {name: root / (f"judge-seed{seed}" if name == "small" else f"judge-{name}-seed{seed}") for name in JUDGES}
    for name, (offset, overrides) in JUDGES.items():
        if not (e_runs[name] / "final.safetensors").is_file():
            facts(["train", "style-classifier", "--data", str(ds), "--run", str(e_runs[name]), f"seed={seed + offset}",
                   *overrides], log)
    e_run = e_runs["small"]
    # One folder per resolved configuration: variants never share a run, while a comment edited
    # in the recipe, or a key moved between the recipe and the overrides, trains nothing again.
    cfg = config_to_dict(load_config(recipe, extra))
    key = hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:8]
    g_run = root / f"g-{key}-seed{seed}"
    t0 = time.perf_counter()
    if not (g_run / "final.safetensors").is_file():
        if g_run.exists():
            shutil.rmtree(g_run)
        facts(["train", "stargan", "--data", str(ds), "--run", str(g_run), "--config", str(recipe),
               f"viseme_checkpoint={viseme}", f"seed={seed}", "threads=1", *extra], log)
    train_s = time.perf_counter() - t0
    onnx = g_run / "export" / "stargan.v1.onnx"
    if not onnx.is_file():
        facts(["export-onnx", str(g_run / "final.safetensors"), "-o", str(g_run / "export" / "stargan.onnx")], log)
    report = g_run / "report"
    if not (report / "metrics.json").is_file():
        facts(["evaluate", str(onnx), str(ds), "--viseme", str(viseme), "--style-classifier",
               str(e_run / "final.safetensors"), "--no-pictures", "--threads", "1", "-o", str(report)], log)
    evaluated = json.loads((report / "metrics.json").read_text(encoding="utf-8"))

    store = open_dataset(ds)
    names = tuple(store.control_names)
    labels = store.style_axes[0][1]
    base = Baselines(store)
    judges = {name: Classifier(run / "final.safetensors", "style", names) for name, run in e_runs.items()}
    e = judges["small"]
    gap = lip_gap_model(BlendshapeMesh.load(default_mesh_dir()), names)
    out_dir = g_run / "transfers"
    for target in labels:
        for h in held:
            dst = out_dir / target / Path(h["path"]).name
            if h["emotion"] != target and not dst.is_file():
                facts(["transfer", h["path"], "--model", str(onnx), "--style", f"emotion={target}",
                       "--from", f"emotion={h['emotion']}", "--threads", "1", "-o", str(dst)], log)
    rows = []
    captured = []
    for h in held:
        x = arkit_values(h["path"]).astype(np.float64)
        captured.append({name: judge(j, x)[0] == h["emotion"] for name, j in judges.items()})
        for target in labels:
            if target == h["emotion"]:
                continue
            outs = {
                "model": arkit_values(out_dir / target / Path(h["path"]).name).astype(np.float64),
                "unchanged": x,
                "mean_offset": base.mean_offset(x, h["emotion"], target),
                "moment_matching": base.moment_matching(x, h["emotion"], target),
            }
            for method, y in outs.items():
                said, share = judge(e, y)
                others = {name: judge(j, y)[0] == target for name, j in judges.items()}
                rows.append({"take": h["take"], "source": h["emotion"], "target": target, "method": method,
                             "judged": said, "hit": said == target, "share": share, "hit_by": others,
                             **content(x, y, names, gap)})
    return {"split": k, "seed": seed, "train_seconds": train_s, "held_out": [h["take"] for h in held],
            "judge_on_captured": {name: f"{sum(c[name] for c in captured)}/{len(captured)}" for name in judges},
            "rows": rows,
            "evaluate": {key: evaluated["transferred"].get(key) for key in
                         ("style_acc", "viseme_agreement", "jaw_correlation", "closures_kept", "cycle_error",
                          "jitter_ratio")}}


def summarise(rows: list[dict]) -> dict[str, dict]:
    """Per method: hits, transfers, mean jawOpen / mouth correlation, closures kept, jitter ratio."""
    out = {}
    for method in METHODS:
        r = [x for x in rows if x["method"] == method]
        jaw = [x["jaw_corr"] for x in r if x["jaw_corr"] is not None]
        mouth = [x["mouth_corr"] for x in r if x["mouth_corr"] is not None]
        closed = sum(x["closed"] for x in r)
        out[method] = {
            "hits": sum(x["hit"] for x in r), "transfers": len(r),
            "hits_by": {name: sum(x.get("hit_by", {}).get(name, False) for x in r) for name in JUDGES},
            "jaw_corr": float(np.mean(jaw)) if jaw else None, "jaw_n": len(jaw),
            "mouth_corr": float(np.mean(mouth)) if mouth else None,
            "closures_kept": sum(x["closed_kept"] for x in r) / closed if closed else None,
            "jitter_ratio": sum(x["jitter"] for x in r) / max(sum(x["jitter_in"] for x in r), 1e-12),
            "jitter_sq_ratio": sum(x["jitter_sq"] for x in r) / max(sum(x["jitter_sq_in"] for x in r), 1e-12),
        }
    return out


def table(summary: dict[str, dict]) -> list[str]:
    def f(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.3f}"

    second = [name for name in JUDGES if name != "small"]
    lines = ["| method | judged target | " + "".join(f"{name} judge | " for name in second)
             + "jawOpen corr | mouth corr | lip closures kept | jitter ratio | squared jitter ratio |",
             "| --- | --- |" + " --- |" * len(second) + " --- | --- | --- | --- | --- |"]
    for method, s in summary.items():
        lines.append(f"| {method} | {s['hits']}/{s['transfers']} | "
                     + "".join(f"{s['hits_by'][name]}/{s['transfers']} | " for name in second)
                     + f"{f(s['jaw_corr'])} (n={s['jaw_n']}) | "
                     f"{f(s['mouth_corr'])} | {f(s['closures_kept'])} | {f(s['jitter_ratio'])} | "
                     f"{f(s['jitter_sq_ratio'])} |")
    return lines


def target_table(rows: list[dict]) -> list[str]:
    """The summary per target emotion: where each method gains or loses (e.g. closures in fearful)."""
    def f(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.3f}"

    lines = ["| target | method | judged target | jawOpen corr | lip closures kept | jitter ratio |",
             "| --- | --- | --- | --- | --- | --- |"]
    for target in sorted({r["target"] for r in rows}):
        for method, s in summarise([r for r in rows if r["target"] == target]).items():
            if method != "unchanged":
                lines.append(f"| {target} | {method} | {s['hits']}/{s['transfers']} | {f(s['jaw_corr'])} | "
                             f"{f(s['closures_kept'])} | {f(s['jitter_ratio'])} |")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="folder with manifest.csv (take, animation, emotion)")
    ap.add_argument("-o", "--out", type=Path, default=Path("out/bench-real"), help="work folder (reused)")
    ap.add_argument("--recipe", type=Path, default=RECIPE, help="StarGAN recipe (TOML)")
    ap.add_argument("--viseme", type=Path, default=None, help="V checkpoint (default: trained on a synthetic corpus)")
    ap.add_argument("--splits", default="0,1", help="held-out splits, comma separated (default 0,1)")
    ap.add_argument("--seeds", default="0", help="G seeds, comma separated (default 0)")
    ap.add_argument("--jobs", type=int, default=1, help="(split, seed) runs at once (default 1)")
    ap.add_argument("--fresh", action="store_true", help="replace the work folder")
    ap.add_argument("overrides", nargs="*", help="extra key=value overrides for facts train stargan")
    args = ap.parse_args()
    if args.fresh and args.out.exists():
        shutil.rmtree(args.out)
    work = args.out.resolve()
    work.mkdir(parents=True, exist_ok=True)
    log = work / "commands.log"
    t = time.perf_counter()
    viseme = args.viseme.resolve() if args.viseme else make_viseme(work, log)
    splits = [int(v) for v in args.splits.split(",")]
    seeds = [int(v) for v in args.seeds.split(",")]
    for k in splits:
        prepare(args.data.resolve(), work / f"split{k}", k, log)
    jobs = [(k, seed) for k in splits for seed in seeds]

    def one(job: tuple[int, int]) -> dict:
        k, seed = job
        return run_one(work, args.data.resolve(), k, seed, args.recipe.resolve(), viseme, args.overrides,
                       work / f"commands-split{k}-seed{seed}.log")

    # The work is in facts subprocesses, so threads run several (split, seed) pairs at once.
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        runs = list(pool.map(one, jobs))
    for (k, seed), run in zip(jobs, runs):
        print(f"\nsplit {k} (held out: {', '.join(run['held_out'])}), seed {seed}: G trained in "
              f"{run['train_seconds']:.0f} s; judges on the unchanged held-out takes: "
              + ", ".join(f"{n} {v}" for n, v in run["judge_on_captured"].items()) + "; "
              "facts evaluate: " + ", ".join(f"{k2} {v:.3f}" for k2, v in run["evaluate"].items() if v is not None))
        print("\n".join(table(summarise(run["rows"]))), flush=True)
    total = summarise([r for run in runs for r in run["rows"]])
    print(f"\nall {len(runs)} runs (splits {args.splits}, seeds {args.seeds}, recipe {args.recipe.name}"
          + (f", {' '.join(args.overrides)}" if args.overrides else "") + f"), {time.perf_counter() - t:.0f} s:")
    print("\n".join(table(total)))
    print("\nper target emotion:")
    print("\n".join(target_table([r for run in runs for r in run["rows"]])))
    with atomic_file(work / "results.json") as tmp:
        tmp.write_text(json.dumps({"recipe": str(args.recipe), "overrides": args.overrides, "runs": runs,
                                   "summary": total}, indent=1), encoding="utf-8")
    print(f"\nwrote {work / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
