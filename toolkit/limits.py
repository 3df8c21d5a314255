"""Bounds on what a file or an option may make facts allocate.

A 3 MB ``.npz`` can declare gigabytes of arrays, and ``--fps 1e7`` asks a resampler for
millions of frames per second of animation; both are refused with one line before any memory
is taken. :data:`MAX_NPZ_BYTES` bounds the arrays one ``.npz`` may hold once loaded (an hour
of a 400-control rig at 60 fps is 350 MB), :data:`MAX_FPS` the frame rates facts reads and
produces. Inputs are bounded before they are read (:mod:`facts.toolkit.input_files`): a
clip's text (:data:`MAX_TEXT_BYTES`), a manifest (:data:`MAX_MANIFEST_BYTES`), a JSON document
(:data:`MAX_JSON_BYTES`, nested at most :data:`MAX_JSON_DEPTH` deep,
:mod:`facts.toolkit.json_input`) and an ONNX model (:data:`MAX_MODEL_BYTES`, protobuf's own
limit). :func:`check_fps` raises :class:`~facts.toolkit.errors.FactsError`.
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


def check_fps(value: float | None, option: str) -> None:
    """Refuse a frame rate that is not finite, not positive or above :data:`MAX_FPS`."""
    if value is None:
        return
    if not (math.isfinite(value) and 0 < value <= MAX_FPS):
        raise FactsError(f"{option} must be a frame rate above 0 and at most {MAX_FPS:g} fps, got {value:g}")
