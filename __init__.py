"""FACTS: facial animation style transfer that keeps lip-sync.

The subpackages are layers, listed in :data:`LAYERS` from the ground floor up; a module
imports only from its own layer and those below it (``tests/test_layering.py`` checks every
import, lazy ones inside functions included), so data flows one way: files -> clips ->
aligned clips -> datasets -> models -> checkpoints -> ONNX -> pictures and measurements.

- ``toolkit``: clips, file formats, manifests, rig profiles, audio, resampling, atomic files;
- ``phonemes``: token inventory, 392 -> 16 viseme map, recogniser, phone sources, aligned files;
- ``synth``: the synthetic paired speech-animation corpus;
- ``datasets``: splits, normalisation, window index, dataset store and loaders;
- ``statistics``: per-style statistics and the transfer methods made of them alone (offset,
  moments, spectral), closed lips kept closed;
- ``train``: networks, losses, config, trainer, checkpoints;
- ``export``: ONNX export, model cards, runtime backends, transfer;
- ``render``: rasteriser, blendshape meshes, PNG/GIF, GLB, OBJ sequences, plots;
- ``evaluation``: metrics, paired ground truth, reports;
- ``commands``: one module per CLI subcommand, and the demo/ablation pipeline they run;
- ``devkit``: helpers shared by the ``bench/`` and ``experiments/`` scripts and the tests.

``facts.cli`` sits on top of the layers up to ``commands``.
"""

__version__ = "0.1.0"

LAYERS = (
    "toolkit", "phonemes", "synth", "datasets", "statistics", "train", "export", "render", "evaluation", "commands",
    "devkit",
)
