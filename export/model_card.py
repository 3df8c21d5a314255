"""Model cards: what an exported ONNX model expects and produces, beside it and inside it.

A card (schema ``facts.model-card`` version 1) is a JSON object with the export version, what
was exported, control names in order, rig and fps, the style axes with their code layout,
the inputs and outputs, the checkpoint it came from (path, SHA-256, step) and the measured
parity error. :func:`embed_card` stores it in the ONNX ``metadata_props`` (key
:data:`METADATA_KEY`, plus a few flat keys engines can show); :func:`write_card` writes the
``.json`` beside the model; :func:`card_from_onnx` reads it back, raising
:class:`~facts.toolkit.errors.FormatError` for a model that is not ours and
:class:`~facts.toolkit.errors.SchemaVersionError` for a card version this build does not know.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from facts import __version__
from facts.datasets.styles import layout
from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FormatError, SchemaVersionError

# Reading a card from onnxruntime's metadata (facts live, facts transfer of an .onnx) imports
# neither torch nor onnx: both take seconds to import on a busy machine.
if TYPE_CHECKING:
    from facts.train.checkpoint import Checkpoint

SCHEMA = "facts.model-card"
VERSION = 1
KNOWN_VERSIONS = (1,)
METADATA_KEY = "facts.model_card"

_IO_DOC = {
    "controls_in": "float32 [batch, frames, N]: rig controls in raw units, in card 'controls' order",
    "style": "float32 [batch, C]: target style code, per-axis one-hot blocks (see 'style_axes'); "
             "blends of codes are allowed",
    "state_in": "float32 [1, batch, hidden]: streaming state from the previous chunk (zeros to start; "
                "the GRU's, and for a causal viseme path also V's and its last viseme probabilities)",
    "controls_out": "float32 [batch, frames, N]: transferred controls in raw units, clamped to the training range",
    "viseme_logits": "float32 [batch, frames, 16]: per-frame logits over the visemes in card 'visemes' order",
    "style_logits": "float32 [batch, C]: per-axis style logits, concatenated as the style code",
    "state_out": "float32 [1, batch, hidden]: streaming state to feed as the next chunk's state_in",
}


def build_card(
    ckpt: Checkpoint,
    ckpt_sha256: str,
    what: str,
    streaming: bool,
    inputs: tuple[str, ...],
    outputs: tuple[str, ...],
    export_version: int,
    parity: dict[str, Any] | None,
    hidden: int,
) -> dict[str, Any]:
    """The card of one export."""
    axes = [(name, labels) for name, labels in ckpt.data.style_axes]
    spans = layout(axes)
    return {
        "schema": SCHEMA,
        "version": VERSION,
        "export_version": export_version,
        "what": what,
        "streaming": streaming,
        "facts_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "opset": 17,
        "rig": ckpt.data.rig,
        "fps": ckpt.data.fps,
        "controls": list(ckpt.data.controls),
        "style_axes": [
            {"name": name, "labels": list(labels), "offset": spans[name].start, "size": len(labels)}
            for name, labels in axes
        ],
        "style_code_length": sum(len(labels) for _, labels in axes),
        "visemes": ckpt.header.get("data", {}).get("visemes"),
        "hidden": hidden,
        # Lists, not objects: the card is written with sorted keys and the order matters.
        "inputs": [{"name": n, "description": _IO_DOC["controls_in" if n == "controls" else n]} for n in inputs],
        "outputs": [{"name": n, "description": _IO_DOC[n]} for n in outputs],
        "checkpoint": {
            "path": str(ckpt.path),
            "sha256": ckpt_sha256,
            "kind": ckpt.kind,
            "step": ckpt.step,
            "dataset_fingerprint": ckpt.data.fingerprint,
        },
        "parity": parity,
    }


def embed_card(model_bytes: bytes, card: dict[str, Any]) -> bytes:
    """The ONNX model with the card in its ``metadata_props``."""
    import onnx

    model = onnx.load_from_string(model_bytes)
    del model.metadata_props[:]
    flat = {
        METADATA_KEY: json.dumps(card, sort_keys=True),
        "facts.export_version": str(card["export_version"]),
        "facts.what": card["what"],
        "facts.fps": str(card["fps"]),
        "facts.controls": ",".join(card["controls"]),
    }
    for k, v in flat.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    model.producer_name = "facts"
    model.producer_version = __version__
    return model.SerializeToString()


def write_card(path: Path, card: dict[str, Any]) -> Path:
    """Write the card as indented JSON, atomically."""
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(card, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return path


def check_card(card: Any, source: str) -> dict[str, Any]:
    """Validate a card's schema and version; return it."""
    if not isinstance(card, dict) or card.get("schema") != SCHEMA:
        raise FormatError(source, "not a facts model (no facts model card); export one with 'facts export-onnx'")
    if card.get("version") not in KNOWN_VERSIONS:
        raise SchemaVersionError(source, SCHEMA, card.get("version"), KNOWN_VERSIONS)
    return card


def card_from_metadata(metadata: dict[str, str], source: str) -> dict[str, Any]:
    """The card stored in a model's metadata map (as onnxruntime returns it)."""
    if METADATA_KEY not in metadata:
        raise FormatError(source, "not a facts model (no facts model card); export one with 'facts export-onnx'")
    try:
        card = json.loads(metadata[METADATA_KEY])
    except json.JSONDecodeError as e:
        raise FormatError(source, f"damaged facts model card: {e}") from None
    return check_card(card, source)


def card_from_onnx(path: str | Path) -> dict[str, Any]:
    """Read the card embedded in an ONNX file."""
    import onnx

    try:
        model = onnx.load(str(path), load_external_data=False)
    except Exception as e:  # onnx raises DecodeError and friends for non-ONNX files
        raise FormatError(path, f"not an ONNX model ({e.__class__.__name__})") from None
    return card_from_metadata({p.key: p.value for p in model.metadata_props}, str(path))
