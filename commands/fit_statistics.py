"""``facts fit-statistics``: the per-style statistics of a dataset, for ``facts transfer --method``."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "fit-statistics"
HELP = "fit per-style statistics of a dataset (for transfer --method offset|moments|spectral)"
DESCRIPTION = """\
Fit, on a dataset's training split, each style's per-control mean, spread and mean power
spectrum, and each control's training range, and write them to a statistics file (JSON,
schema facts.style-statistics v1). facts transfer --method uses it to move a take to another
style with no trained model: the mean offset, moment matching, or spectral matching (the
take's motion reshaped to the target style's spectrum, then moment matching). The best of
these is what a trained model has to beat: facts evaluate measures them beside every model.

The file also carries the face mesh's lip gap (the bundled ARKit face, or --mesh), so that
every statistical transfer keeps closed lips closed (the definition facts evaluate's "lip
closures kept" uses). A rig the mesh does not drive gets no closure model, and says so.

examples:
  facts fit-statistics ds-real -o ds-real/statistics.json
  facts transfer takes/sad_02.csv --method spectral --statistics ds-real/statistics.json \\
      --from emotion=sad --style emotion=happy -o happy.csv
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="dataset directory (facts build-dataset)")
    p.add_argument("-o", "--out", type=Path, required=True, help="statistics file to write (.json)")
    p.add_argument("--split", default="train", help="split to fit on (default train)")
    p.add_argument("--mesh", type=Path, default=None,
                   help="face mesh folder for the lip gap (default: the bundled ARKit face)")


def run(args: argparse.Namespace) -> int:
    from facts.datasets.store import open_dataset
    from facts.evaluation.metrics import lip_gap_for
    from facts.render.blendshape_mesh import BlendshapeMesh, default_mesh_dir
    from facts.statistics.fit import StyleStatistics, write_statistics

    store = open_dataset(args.dataset)
    stats = StyleStatistics.from_store(store, args.split)
    gap, why = lip_gap_for(BlendshapeMesh.load(args.mesh or default_mesh_dir()), stats.controls)
    stats = stats.with_lip_gap(gap)
    write_statistics(stats, args.out)
    print(f"wrote {args.out}: {len(stats.styles)} styles of {len(stats.controls)} controls from {stats.source}")
    for key, m in sorted(stats.styles.items()):
        shown = ", ".join(f"{a}={labels[v]}" for (a, labels), v in zip(stats.axes, key))
        print(f"  {shown}: {m.frames} frames ({m.frames / stats.fps:.1f} s)")
    print("closures: kept (lip gap of " + gap.source + ")" if gap is not None else f"closures: not enforced ({why})")
    return 0
