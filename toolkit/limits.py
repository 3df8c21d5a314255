"""Bounds on what a file or an option may make facts allocate.

A 3 MB ``.npz`` can declare gigabytes of arrays, and ``--fps 1e7`` asks a resampler for
millions of frames per second of animation; both are refused with one line before any memory
is taken. :data:`MAX_NPZ_BYTES` bounds the arrays one ``.npz`` may hold once loaded (an hour
of a 400-control rig at 60 fps is 350 MB), :data:`MAX_FPS` the frame rates facts reads and
produces. Inputs are bounded before they are read (:mod:`facts.toolkit.input_files`): a
clip's text (:data:`MAX_TEXT_BYTES`), a manifest (:data:`MAX_MANIFEST_BYTES`), a JSON document
(:data:`MAX_JSON_BYTES`, nested at most :data:`MAX_JSON_DEPTH` deep,
:mod:`facts.toolkit.json_input`) and an ONNX model (:data:`MAX_MODEL_BYTES`, protobuf's own
limit). A network is bounded by what building it would allocate: at most
:data:`MAX_NETWORK_PARAMETERS` parameters and :data:`MAX_NETWORK_BLOCKS` residual blocks, so
``net.hidden=100000000`` or a checkpoint header's ``hidden: 1048576`` is one line, not a
request for terabytes (:func:`check_network_size`). :func:`check_fps` and
:func:`check_network_size` raise :class:`~facts.toolkit.errors.FactsError`.
"""

from __future__ import annotations

import math

from .errors import FactsError

MAX_NPZ_BYTES = 1 << 30
MAX_FPS = 1000.0
# An hour of a 400-control rig at 60 fps written as CSV is about 1 GB.
MAX_TEXT_BYTES = 1 << 30
# A million takes with their transcripts.
MAX_MANIFEST_BYTES = 256 << 20
# meta.json of a dataset records every take's sources; a few hundred bytes each.
MAX_JSON_BYTES = 256 << 20
MAX_JSON_DEPTH = 64
MAX_MODEL_BYTES = 2 << 30
# The paper's networks hold about a million parameters each; 2**28 float32 weights are 1 GiB (4 GiB
# with the gradients and Adam's two moments), more than any FACTS network needs.
MAX_NETWORK_PARAMETERS = 1 << 28
# Residual blocks of one network, encoder and decoder together (the paper has 4); each is a few Python
# objects, so tiny blocks by the million would exhaust memory under the parameter bound.
MAX_NETWORK_BLOCKS = 256


def check_fps(value: float | None, option: str) -> None:
    """Refuse a frame rate that is not finite, not positive or above :data:`MAX_FPS`."""
    if value is None:
        return
    if not (math.isfinite(value) and 0 < value <= MAX_FPS):
        raise FactsError(f"{option} must be a frame rate above 0 and at most {MAX_FPS:g} fps, got {value:g}")


def _bytes(n: int) -> str:
    for unit, scale in (("PB", 1e15), ("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n} bytes"


def check_network_size(parameters: int, blocks: int, subject: str, network: str = "a network of") -> None:
    """Refuse a network of more than :data:`MAX_NETWORK_PARAMETERS` parameters or
    :data:`MAX_NETWORK_BLOCKS` residual blocks: "``subject`` makes ``network`` N parameters ..."
    (``subject`` names the settings that asked for it, ``network`` may say "networks of at least")."""
    if parameters > MAX_NETWORK_PARAMETERS:
        raise FactsError(f"{subject} makes {network} {parameters:.3g} parameters ({_bytes(4 * parameters)} of "
                         f"float32 weights), more than the {MAX_NETWORK_PARAMETERS:.3g} facts builds")
    if blocks > MAX_NETWORK_BLOCKS:
        raise FactsError(f"{subject} makes {network} {blocks} residual blocks, more than the "
                         f"{MAX_NETWORK_BLOCKS} facts builds")
