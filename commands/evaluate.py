"""``facts evaluate``: measure a style-transfer model (style, lip-sync, content, ground truth)."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "evaluate"
HELP = "measure a trained model beside the statistics: style (three judges), lip-sync, content, error to truth"
DESCRIPTION = """\
Transfer every take of a dataset split to every other label of every style axis and back,
and measure the result beside the same measurements of the real takes ("captured") and of
four unpaired baselines estimated on the training split, as facts transfer --method runs
them (clipped to the training range widened to the take's span, closed lips kept closed):
the unchanged input, the mean shift (the input plus the mean per-control difference between
the styles), moment matching ((x - mean_s) / sd_s * sd_t + mean_t) and spectral matching
(the motion reshaped to the target style's power spectrum, then moment matching).

  style       accuracy of the independent style classifier E on the changed axis, per
              axis, and tables by (source, target) label
  lip-sync    viseme agreement V(G(x, s')) vs V(x) and vs the aligned audio visemes;
              bilabial closure: of the frames the audio calls p b m, the share whose
              midline lip gap on the ARKit face (--mesh) is under 3 mm, also per p b m
              span; the mouth controls' mean absolute change
  content     cycle error |G(G(x, s'), s) - x| and jitter (mean |second difference|) with
              its ratio to the source's, pooled over every frame and each transfer's
              averaged; and, needing no audio, the correlation of jawOpen
              with the input, the mean correlation of the mouth controls that move, and
              lip closures kept (input frames under 3 mm that stay under 3 mm)
  paired      on a `facts synth` corpus, the error to the true take in the target style
              (frames matched through the stored time warps): whole face, mouth, eyes and
              brows, and the face's by the axis that changed, for the model and each
              baseline

MODEL is a StarGAN checkpoint (run in PyTorch) or an exported generator .onnx (run in
onnxruntime). V and E default to the checkpoints the StarGAN was trained with; they
may come from another dataset of the same rig and frame rate (e.g. a V from a facts synth
corpus for takes without audio): their controls are found by name. Writes
REPORT_DIR/metrics.json (schema facts.metrics v3), REPORT_DIR/report.md with curve,
training, confusion and face-preview pictures, and REPORT_DIR/report.html, the same page
for a browser with videos of a few held-out takes (source | transferred | true target,
with their audio; needs the `video` extra) that works offline from the folder.

Style is judged four ways, and the lowest counts: by E (the most frequent label over its
windows), and by three statistical judges of another family, fitted on the training split: a
linear classifier of per-second levels and spreads of every control, one of dynamics
(autocorrelations and velocity spread, which no offset or gain can move), and one of the
motion's spectrum (band shares and the velocity's shape, blind to offsets and gains too). With a performer
axis (actor) they read each take relative to its performer's training takes. The table's
last line sets the model against each statistic (mean shift, moment and spectral matching, as
facts transfer --method runs them) on this data, by how often the lowest judge names the
target, lip closures kept, mouth motion kept and jitter: the model beats every statistic, or one
beats it (use that --method), or they trade off (what each keeps better, beside how often it is
judged the target).

--takes MANIFEST measures takes that are not in the dataset (a manifest with the dataset's
style columns), e.g. when the dataset was built from every take you have. When they are of a
performer the training never saw, --reference TAKE (that performer in --reference-style, by
default emotion=neutral) runs the model and the statistics relative to their face, as facts
transfer --reference does, and the statistical judges read every training take relative to its
performer's takes in that style and the measured takes relative to the reference.

examples:
  facts evaluate runs/g/best.safetensors data/corpus -o reports/g
  facts evaluate exports/real.v1.onnx ds-real --takes held-out/manifest.csv -o reports/real
  facts evaluate exports/real.v1.onnx ds-real --takes new_actor/manifest.csv \\
      --reference new_actor/neutral.csv -o reports/new-actor
  facts evaluate exports/stargan.v1.onnx data/corpus --split test \\
      --viseme runs/v/best.safetensors --style-classifier runs/e/best.safetensors -o reports/g-onnx
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", type=Path, help="StarGAN checkpoint (.safetensors) or generator export (.onnx)")
    p.add_argument("dataset", type=Path, help="dataset directory (facts build-dataset)")
    p.add_argument("--split", default="val", choices=("train", "val", "test"), help="split to measure (default val)")
    p.add_argument("--takes", type=Path, default=None,
                   help="measure the takes of this manifest (outside the dataset, with style columns) instead of a "
                        "split; the baselines and judges still come from the dataset's training split")
    p.add_argument("--reference", type=Path, default=None,
                   help="with --takes: a take of their performer in --reference-style (a performer the training "
                        "never saw), so the model, the statistics and the judges read them relative to it")
    p.add_argument("--reference-style", default=None,
                   help="the reference take's style (default emotion=neutral when the dataset has that label)")
    p.add_argument("--viseme", type=Path, default=None, help="viseme classifier V (default: the run's)")
    p.add_argument("--style-classifier", type=Path, default=None, help="style classifier E (default: the run's)")
    p.add_argument("--mesh", type=Path, default=None,
                   help="blendshape mesh for the lip gap (default: bundled ARKit face)")
    p.add_argument("--max-takes", type=int, default=None, help="measure at most this many takes of the split")
    p.add_argument("--threads", type=int, default=None, help="onnxruntime threads for an .onnx model")
    p.add_argument("--no-pictures", action="store_true", help="write metrics.json and report.md without pictures")
    p.add_argument("-o", "--out", type=Path, default=Path("report"), help="report folder (default ./report)")


def run(args: argparse.Namespace) -> int:
    from facts.datasets.store import open_dataset
    from facts.evaluation.models import Classifier, default_classifier, open_model, run_dir_of
    from facts.evaluation.report import METRICS_FILE, summary_lines, write_report
    from facts.evaluation.runner import evaluate, held_out_takes
    from facts.render.blendshape_mesh import BlendshapeMesh
    from facts.toolkit.errors import FactsError

    if args.max_takes is not None and args.max_takes < 1:
        raise FactsError(f"--max-takes must be at least 1, got {args.max_takes}")
    if args.out.exists() and not args.out.is_dir():
        raise FactsError(f"{args.out}: is a file; -o names the report folder to write")
    mut = open_model(args.model, args.threads)
    store = open_dataset(args.dataset)
    controls = tuple(store.control_names)
    v_path = default_classifier(args.viseme, mut.config, "viseme_checkpoint")
    e_path = default_classifier(args.style_classifier, mut.config, "style_checkpoint")
    rig, fps = str(store.rig), float(store.fps)
    viseme = Classifier(v_path, "viseme", controls, rig, fps) if v_path else None
    style = Classifier(e_path, "style", controls, rig, fps) if e_path else None
    mesh = BlendshapeMesh.load(args.mesh) if args.mesh else None
    held = held_out_takes(args.takes, store) if args.takes is not None else None
    reference, reference_style = _reference(args, store)
    result = evaluate(mut.generator, store, args.split, viseme, style, mesh, args.max_takes, held, reference,
                      reference_style)
    report = write_report(args.out, result.metrics, result, run_dir_of(mut.checkpoint), not args.no_pictures)
    print("\n".join(summary_lines(result.metrics)))
    for note in result.notes:
        print(f"note: {note}")
    print(f"\nwrote {args.out / METRICS_FILE}\n      {report}\n      {report.with_name('report.html')}")
    return 0


def _reference(args: argparse.Namespace, store):
    """``--reference`` as the dataset's frames and ``--reference-style`` as a style, or ``(None, None)``."""
    from facts.evaluation.runner import dataset_frames
    from facts.export.transfer import reference_style
    from facts.toolkit.errors import FactsError

    if args.reference is None:
        if args.reference_style is not None:
            raise FactsError("--reference-style describes --reference: give the reference take too")
        return None, None
    if args.takes is None:
        raise FactsError("--reference is a take of the performer of --takes: give the takes to measure too")
    style = reference_style(args.reference_style, store.style_axes)
    return dataset_frames(args.reference, store, str(args.reference)), style
