"""Model cards: what an exported ONNX model expects and produces, beside it and inside it.

A card (schema ``facts.model-card`` version 5) is a JSON object with the export version, what
was exported, control names in order, rig and fps, the style axes with their code layout,
the inputs and outputs, how a generator keeps closed lips closed itself (``closures``: the
take quantile and the controls it blends back, or null when it does not; version 2 cards, read
as well, lack it), whether it gives back the input's jitter (``jitter``: the smoothing's
``band_frames`` and the ``scope``, ``take`` or ``control``, or null; version 2 and 3 cards lack it,
version 4 cards its scope, which was per control then), the checkpoint it came
from (path, SHA-256, step), the measured parity error and ``model_sha256``: the SHA-256 of the
ONNX graph (the model without its ``metadata_props``) followed by the card itself (without that
field). The card is as much
part of the model as its weights (it says which column is which control, the rate, the
labels), so an edited card (swapped or renamed controls, another fps or rig) no longer
matches its hash and is refused, as is a card moved onto another graph.

:func:`embed_card` seals the card (:func:`sealed_card`) and stores it in the ONNX
``metadata_props`` (key :data:`METADATA_KEY`, plus a few flat keys engines can show);
:func:`card_text` is the ``.json`` written beside the model. :func:`read_onnx` reads a model's
bytes (a regular file within :data:`facts.toolkit.limits.MAX_MODEL_BYTES`) and returns them
with its card, checked by :func:`check_card` (schema, types and ranges: an fps above 0 and
at most :data:`facts.toolkit.limits.MAX_FPS`, distinct controls, a style layout that tiles
the code, a known rig) and against its hash. The ONNX protobuf is walked here, without the
``onnx`` package (reading a card imports neither torch nor onnx: both take seconds on a busy
machine). Raises :class:`~facts.toolkit.errors.FormatError` for a model that is not ours, a
damaged or edited card, and a card of version 1 (written before cards were hashed: export it
again), :class:`~facts.toolkit.errors.SchemaVersionError` for a version this build does not know.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from facts import __version__
from facts.datasets.styles import layout
from facts.toolkit import limits
from facts.toolkit.errors import FormatError, SchemaVersionError
from facts.toolkit.input_files import read_input
from facts.toolkit.json_input import Bool, List, Nullable, Num, Obj, Str, check, loads
from facts.toolkit.rigs import RIG_NAMES

if TYPE_CHECKING:
    from facts.train.checkpoint import Checkpoint

SCHEMA = "facts.model-card"
VERSION = 5
KNOWN_VERSIONS = (2, 3, 4, 5)
METADATA_KEY = "facts.model_card"
HASH_KEY = "model_sha256"
#: What an export can hold.
#: What a generator's ``style`` input holds: the target's code, or the take's own code then the target's.
STYLE_INPUTS = ("target", "source+target")
#: Over what an export keeps the input's jitter (``net.jitter_scope``; torch-free, as card reading is).
JITTER_SCOPES = ("take", "control")
WHAT = ("generator", "viseme", "style-classifier")
# ModelProto's field number of metadata_props (onnx.proto).
_METADATA_FIELD = 14

_NAMED = Obj({"name": Str()})
CARD_SPEC = Obj({
    "export_version": Num(0, whole=True),
    "what": Str(choices=WHAT),
    "streaming": Bool(),
    "rig": Str(choices=(*RIG_NAMES, "custom")),
    "fps": Num(0, limits.MAX_FPS, above=True),
    "controls": List(Str(), min_len=1, unique=True),
    "style_axes": List(Obj({"name": Str(), "labels": List(Str(), min_len=1, unique=True),
                            "offset": Num(0, whole=True), "size": Num(1, whole=True)})),
    "style_code_length": Num(0, whole=True),
    "style_input": Str(choices=STYLE_INPUTS),
    "visemes": Nullable(List(Str(), min_len=1, unique=True)),
    "hidden": Num(1, 1 << 20, whole=True),
    "inputs": List(_NAMED, min_len=1),
    "outputs": List(_NAMED, min_len=1),
    "checkpoint": Obj({"path": Str(empty=True), "sha256": Str(empty=True), "step": Num(0, whole=True)}),
    "parity": Nullable(Obj({"max_abs_error": Num(0)})),
}, optional={
    "closures": Nullable(Obj({"take_quantile": Num(0, 1), "controls": List(Str(), min_len=1, unique=True)})),
    "jitter": Nullable(Obj({"band_frames": Num(3, whole=True)}, optional={"scope": Str(choices=JITTER_SCOPES)})),
})
"""The fields a card must hold, and their types and ranges (:mod:`facts.toolkit.json_input`)."""

_IO_DOC = {
    "controls_in": "float32 [batch, frames, N]: rig controls in raw units, in card 'controls' order",
    "style": "float32 [batch, C]: target style code, per-axis one-hot blocks (see 'style_axes'); "
             "blends of codes are allowed; with 'style_input' source+target, [batch, 2C]: the take's own "
             "code, then the target's",
    "state_in": "float32 [1, batch, hidden]: streaming state from the previous chunk (zeros to start; "
                "the GRU's, and for a causal viseme path also V's and its last viseme probabilities)",
    "controls_out": "float32 [batch, frames, N]: transferred controls in raw units, clamped to the training range",
    "viseme_logits": "float32 [batch, frames, 16]: per-frame logits over the visemes in card 'visemes' order",
    "style_logits": "float32 [batch, C]: per-axis style logits, concatenated as the style code",
    "state_out": "float32 [1, batch, hidden]: streaming state to feed as the next chunk's state_in",
}


def _generator_options(ckpt: Any) -> Any:
    """A StarGAN checkpoint's generator options, or None for another checkpoint."""
    spec = ckpt.specs.get("generator") if ckpt.kind == "stargan" else None
    return None if spec is None else spec.generator


def needs_source(ckpt: Any) -> bool:
    """Whether a checkpoint's generator reads the take's own style code before the target's (``net.base``)."""
    options = _generator_options(ckpt)
    return bool(options is not None and options.base)


def closure_keeping(ckpt: Any) -> dict[str, Any] | None:
    """A checkpoint's generator's own way of keeping closed lips closed (``net.keep_closures``) as the
    card's ``closures`` field, or None when it does not keep them."""
    options = _generator_options(ckpt)
    if options is None or not options.keep_closures > 0:
        return None
    controls = list(ckpt.data.controls)
    chosen = [controls[c] for c in options.closure_columns] if options.closure_columns else controls
    return {"take_quantile": float(options.closure_quantile), "controls": chosen}


def jitter_keeping(ckpt: Any) -> dict[str, Any] | None:
    """Whether a checkpoint's generator gives back the input's jitter at transfer (``net.keep_jitter``)
    as the card's ``jitter`` field (its band and scope), or None when it does not."""
    options = _generator_options(ckpt)
    if options is None or options.jitter_scope is None:
        return None
    return {"band_frames": int(options.keep_jitter), "scope": options.jitter_scope}


def jitter_scope(card: dict[str, Any]) -> str | None:
    """Over what a generator card's model keeps the input's jitter (``take`` or ``control``), or None
    when it does not say or does not keep it; a version 4 card's jitter was kept per control."""
    jitter = card.get("jitter")
    return None if jitter is None else str(jitter.get("scope", "control"))


def style_width(card: dict[str, Any]) -> int:
    """The width of a generator card's ``style`` input: the code's, or twice it for ``source+target``."""
    return card["style_code_length"] * (2 if card.get("style_input") == "source+target" else 1)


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
        "style_input": "source+target" if needs_source(ckpt) else "target",
        "visemes": ckpt.header.get("data", {}).get("visemes"),
        "hidden": hidden,
        "closures": closure_keeping(ckpt) if what == "generator" else None,
        "jitter": jitter_keeping(ckpt) if what == "generator" else None,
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


def _canonical(card: dict[str, Any]) -> bytes:
    return json.dumps({k: v for k, v in card.items() if k != HASH_KEY}, sort_keys=True,
                      separators=(",", ":")).encode("utf-8")


def card_hash(graph_bytes: bytes, card: dict[str, Any]) -> str:
    """SHA-256 of the graph (the model's bytes without ``metadata_props``) and the card (without its hash)."""
    return hashlib.sha256(graph_bytes + b"\0" + _canonical(card)).hexdigest()


def _graph_bytes(model_bytes: bytes) -> tuple[Any, bytes]:
    """The ONNX model of ``model_bytes`` with its metadata cleared and facts as producer, and its bytes."""
    import onnx

    model = onnx.load_from_string(model_bytes)
    del model.metadata_props[:]
    model.producer_name = "facts"
    model.producer_version = __version__
    return model, model.SerializeToString()


def sealed_card(model_bytes: bytes, card: dict[str, Any]) -> dict[str, Any]:
    """``card`` with its ``model_sha256`` for the model of ``model_bytes`` (as :func:`embed_card` stores it)."""
    return {**card, HASH_KEY: card_hash(_graph_bytes(model_bytes)[1], card)}


def embed_card(model_bytes: bytes, card: dict[str, Any]) -> bytes:
    """The ONNX model with the card, sealed (:func:`sealed_card`), in its ``metadata_props``."""
    model, graph = _graph_bytes(model_bytes)
    card = {**card, HASH_KEY: card_hash(graph, card)}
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
    return model.SerializeToString()


def card_text(card: dict[str, Any]) -> str:
    """The card as the indented JSON written beside a model."""
    return json.dumps(card, indent=2, sort_keys=True) + "\n"


def check_card(card: Any, source: str | Path) -> dict[str, Any]:
    """Validate a card's schema, version, fields and style layout (see the module doc); return it."""
    if not isinstance(card, dict) or card.get("schema") != SCHEMA:
        raise FormatError(source, "not a facts model (no facts model card); export one with 'facts export-onnx'")
    if card.get("version") == 1:
        raise FormatError(source, "a model card of version 1, written before facts checked cards against their "
                          "model; export the model again with 'facts export-onnx'")
    if card.get("version") not in KNOWN_VERSIONS:
        raise SchemaVersionError(source, SCHEMA, card.get("version"), KNOWN_VERSIONS)
    check(card, CARD_SPEC, source, "model card")
    for field, since in (("closures", 3), ("jitter", 4)):
        if card["version"] >= since and field not in card:
            raise FormatError(source, f"a model card of version {card['version']} without its {field!r} field "
                              "(damaged or edited?)")
    if card["version"] >= 5 and card.get("jitter") is not None and "scope" not in card["jitter"]:
        raise FormatError(source, f"a model card of version {card['version']} whose 'jitter' field lacks its "
                          "'scope' (damaged or edited?)")
    unknown = set((card.get("closures") or {}).get("controls", ())) - set(card["controls"])
    if unknown:
        raise FormatError(source, f"model card field 'closures' names controls the model does not have: "
                          f"{', '.join(sorted(unknown))}")
    offset = 0
    for k, axis in enumerate(card["style_axes"]):
        if axis["offset"] != offset or axis["size"] != len(axis["labels"]):
            raise FormatError(source, f"model card field 'style_axes[{k}]' ({axis['name']!r}) does not follow the "
                              f"axes before it (offset {axis['offset']}, size {axis['size']}, "
                              f"{len(axis['labels'])} labels)")
        offset += axis["size"]
    if offset != card["style_code_length"]:
        raise FormatError(source, f"model card field 'style_code_length' is {card['style_code_length']} but the "
                          f"axes make a code of {offset}")
    if len({a["name"] for a in card["style_axes"]}) != len(card["style_axes"]):
        raise FormatError(source, "model card field 'style_axes' names an axis twice")
    return card


def _varint(data: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while shift < 64:
        if pos >= len(data):
            raise ValueError("cut short")
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, pos
        shift += 7
    raise ValueError("a varint of over ten bytes")


def _records(data: bytes) -> list[tuple[int, int, int, int]]:
    """(field number, start, value start, end) of each record of protobuf message ``data``."""
    out = []
    pos = 0
    while pos < len(data):
        start = pos
        key, pos = _varint(data, pos)
        field, wire = key >> 3, key & 7
        value = pos
        if wire == 0:
            _, pos = _varint(data, pos)
        elif wire == 1:
            pos += 8
        elif wire == 2:
            n, value = _varint(data, pos)
            pos = value + n
        elif wire == 5:
            pos += 4
        else:
            raise ValueError(f"wire type {wire}")
        if pos > len(data):
            raise ValueError("cut short")
        out.append((field, start, value, pos))
    return out


def split_model(data: bytes, source: str | Path) -> tuple[bytes, dict[str, str]]:
    """(the model's bytes without ``metadata_props``, its metadata as a dict) of ONNX ``data``."""
    graph = bytearray()
    metadata: dict[str, str] = {}
    try:
        for field, start, value, end in _records(data):
            if field != _METADATA_FIELD:
                graph += data[start:end]
                continue
            inner = data[value:end]
            entry = {f: inner[v:e].decode("utf-8") for f, _, v, e in _records(inner)}
            metadata[entry.get(1, "")] = entry.get(2, "")
    except (ValueError, UnicodeDecodeError) as e:
        raise FormatError(source, f"not an ONNX model (its protobuf is {e})") from None
    return bytes(graph), metadata


def read_onnx(path: str | Path) -> tuple[bytes, dict[str, Any]]:
    """An ONNX export's bytes and its card, checked (fields, then hash; see the module doc)."""
    data = read_input(path, "ONNX model", limits.MAX_MODEL_BYTES)
    graph, metadata = split_model(data, path)
    if METADATA_KEY not in metadata:
        raise FormatError(path, "not a facts model (no facts model card); export one with 'facts export-onnx'")
    card = check_card(loads(metadata[METADATA_KEY], path, "the model card"), path)
    if card.get(HASH_KEY) != card_hash(graph, card):
        raise FormatError(path, "the model card does not match the model (its model_sha256 differs): the card or "
                          "the graph was edited or damaged; export the model again with 'facts export-onnx'")
    return data, card


def card_from_onnx(path: str | Path) -> dict[str, Any]:
    """Read the card embedded in an ONNX file (checked, see :func:`read_onnx`)."""
    return read_onnx(path)[1]
