"""``facts demo``: the README's main command: the whole pipeline on bundled and synthetic data."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "demo"
HELP = "run the whole pipeline (synth -> align -> dataset -> train -> export -> transfer -> evaluate)"
DESCRIPTION = """\
Run every stage of FACTS end to end with no input of your own, through the same commands
you would type:

  1. the real Live Link Face take bundled in samples/livelinkface (S07-001.csv, MIT):
     `facts convert` to 60 fps .npz and CSV, and `facts info`
  2. `facts synth`: a small paired corpus (default 2 minutes, 2 actors x neutral/happy/sad)
  3. `facts align --source textgrid`: per-frame visemes from the corpus's true phones
  4. `facts build-dataset`: windows, styles, statistics; whole sentences held out for val
  5. `facts train viseme`, `style-classifier` and `stargan` with the shipped recipes
     (recipes/*.toml: small networks, short runs, the settings that move the style on a CPU)
  6. `facts export-onnx`: the generator as a versioned ONNX model with its card
  7. `facts transfer`: a held-out take and the real S07-001 take to another emotion
  8. `facts evaluate`: metrics.json and report.md (style accuracy, lip-sync, bilabial
     closure, cycle, jitter, error to the true paired take against baselines)

It prints where every output is and the headline metrics, the model's error to the true
paired take beside the unpaired baselines'. The models are small so it runs on two CPU
cores in minutes. --quick does the same with toy sizes (about a minute).
A previous demo in the output folder is replaced; any other non-empty folder needs --force.

examples:
  facts demo
  facts demo --quick -o out/demo-quick
  facts demo --minutes 5 -o out/demo-5min
"""

MARKER = "demo.json"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--out", type=Path, default=Path("out/demo"), help="output folder (default: out/demo)")
    p.add_argument("--quick", action="store_true", help="toy sizes: every stage in about a minute (for tests)")
    p.add_argument("--minutes", type=float, default=None, help="corpus length in minutes (default 2; ignored by --quick)")
    p.add_argument("--seed", type=int, default=0, help="seed for the corpus, split and training (default 0)")
    p.add_argument("--force", action="store_true", help="replace a non-empty output folder that is not a demo's")


def _prepare(out: Path, force: bool) -> None:
    import shutil

    from facts.toolkit.errors import FactsError

    if out.exists():
        if not out.is_dir():
            raise FactsError(f"{out}: exists and is not a folder")
        if any(out.iterdir()) and not (out / MARKER).exists() and not force:
            raise FactsError(f"{out}: not empty and not a previous demo's output (pass --force to replace it)")
        shutil.rmtree(out)
    out.mkdir(parents=True)


def _first_val_take(data: Path) -> tuple[str, dict[str, str]]:
    from facts.datasets.store import open_dataset

    store = open_dataset(data)
    row = int(store.takes.in_split("val")[0])
    styles = {name: labels[int(i)] for (name, labels), i in zip(store.style_axes, store.takes.styles[row])}
    return store.takes.take[row], styles


def _other(labels: tuple[str, ...], current: str, prefer: str = "happy") -> str:
    return prefer if prefer in labels and prefer != current else next(v for v in labels if v != current)


def run(args: argparse.Namespace) -> int:
    import json
    import time

    import facts
    from facts.toolkit.manifest import read_manifest
    from facts.commands._pipeline import DEMO, QUICK, cli, make_dataset, train_classifiers, train_stargan
    from facts.evaluation.report import headline_lines, read_metrics
    from facts.toolkit.atomic import atomic_file
    from facts.toolkit.errors import FactsError

    sizes = QUICK if args.quick else DEMO
    if args.minutes is not None and not args.quick:
        if not args.minutes > 0:
            raise FactsError(f"--minutes must be a positive number, got {args.minutes:g}")
        sizes = type(sizes)(**{**sizes.__dict__, "minutes": args.minutes})
    out: Path = args.out.resolve()
    _prepare(out, args.force)
    start = time.perf_counter()
    log: list[tuple[str, float]] = []

    # 1. a real capture: read, resample, write, describe
    take = Path(facts.__file__).resolve().parent / "samples" / "livelinkface" / "S07-001.csv"
    real = out / "real"
    npz, csv = real / "S07-001-60fps.npz", real / "S07-001-60fps.csv"
    cli(["convert", str(take), str(npz), "--fps", "60"], log)
    cli(["convert", str(npz), str(csv)], log)
    cli(["info", str(take), str(npz)], log)

    # 2-5. corpus, alignment, dataset, the three networks
    manifest, data = make_dataset(out, sizes, args.seed, log)
    viseme, style = train_classifiers(out, data, sizes, args.seed, log)
    stargan = train_stargan(out / "runs" / "stargan", data, sizes, viseme, style, "viseme", args.seed, log)

    # 6. export
    cli(["export-onnx", str(stargan), "-o", str(out / "exports" / "stargan.onnx")], log)
    onnx = out / "exports" / "stargan.v1.onnx"

    # 7. transfer a held-out take and the real take
    take_id, styles = _first_val_take(data)
    row = next(r for r in read_manifest(manifest).rows if r.take == take_id)
    axes = dict(_axes(data))
    target = _other(axes["emotion"], styles["emotion"])
    transferred = out / "transferred"
    cli(["transfer", str(row.animation), "--model", str(onnx), "--style", f"emotion={target}",
         "--from", ",".join(f"{k}={v}" for k, v in styles.items()), "-o", str(transferred / f"{take_id}-{target}.csv")], log)
    real_from = {"emotion": "neutral" if "neutral" in axes["emotion"] else axes["emotion"][0],
                 **{k: v[0] for k, v in axes.items() if k != "emotion"}}
    real_target = _other(axes["emotion"], real_from["emotion"])
    real_out = transferred / f"S07-001-{real_target}.csv"
    cli(["transfer", str(take), "--model", str(onnx), "--style", f"emotion={real_target}",
         "--from", ",".join(f"{k}={v}" for k, v in real_from.items()), "-o", str(real_out)], log)

    # 8. evaluate the exported model
    report = out / "report"
    cli(["evaluate", str(onnx), str(data), "-o", str(report)], log)

    seconds = time.perf_counter() - start
    metrics = read_metrics(report / "metrics.json")
    summary = {"schema": "facts.demo", "version": 1, "quick": bool(args.quick), "seconds": round(seconds, 1),
               "stages": [{"stage": s, "seconds": round(t, 1)} for s, t in log]}
    with atomic_file(out / MARKER) as tmp:
        tmp.write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")

    print("\n" + "=" * 72)
    print(f"facts demo finished in {seconds:.0f} s ({'quick' if args.quick else 'default'} sizes); outputs:")
    for label, path in (
        ("real take, 60 fps", npz), ("  and as CSV", csv), ("synthetic corpus", manifest), ("dataset", data),
        ("viseme classifier", viseme), ("style classifier", style), ("StarGAN", stargan), ("ONNX export", onnx),
        ("transferred take", transferred / f"{take_id}-{target}.csv"), ("transferred real take", real_out),
        ("metrics", report / "metrics.json"), ("report", report / "report.md"),
    ):
        print(f"  {label:<22} {path}")
    print("\nheadline metrics (held-out takes):")
    print("\n".join("  " + line for line in headline_lines(metrics)))
    print(f"  (all figures: {report / 'report.md'})")
    return 0


def _axes(data: Path) -> list[tuple[str, tuple[str, ...]]]:
    from facts.datasets.store import open_dataset

    return [(n, tuple(labels)) for n, labels in open_dataset(data).style_axes]
