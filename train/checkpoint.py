"""Versioned model checkpoints: safetensors weights plus a JSON header in their metadata.

A checkpoint file (``*.safetensors``) holds one or more networks ("parts": ``viseme``,
``style``, or ``generator``/``discriminator``/``generator_ema`` for a StarGAN run) with tensor
names ``<part>.<parameter>``, and under the metadata key ``facts`` a JSON header
(:data:`SCHEMA` version :data:`VERSION`): facts version, git commit when known, model kind,
the merged training config, each part's :class:`~facts.train.networks.NetSpec` (its typed
options; version 1 kept them in an untyped ``extra`` dict, converted on load by
:func:`spec_from_json`, which refuses a network trained with an option removed since, naming
its config key), control names
and rig, frame rate, style axes and labels, normalisation mean/std, per-control min/max of the
training data (raw units), the viseme set, the dataset fingerprint, the step, the latest
validation metrics and ``tensors_sha256``, a content hash of every tensor (name, dtype, shape,
bytes). Loading never unpickles anything, checks the header against :data:`HEADER_SPEC`
(``step: "x"``, ``parts: 5`` or ``data.fps: 0`` is one line naming the checkpoint and the
field; a part's network larger than :func:`facts.toolkit.limits.check_network_size` allows is
refused before anything is allocated), verifies that hash (a flipped byte is a damaged
checkpoint, not a slightly different model) and refuses non-finite weights, naming the tensor.

- :func:`save_checkpoint` writes one atomically; :func:`load_checkpoint` reads it back as a
  :class:`Checkpoint` and refuses an unknown schema version (:class:`SchemaVersionError`) or
  a file that is not a facts checkpoint (:class:`FormatError`);
- :func:`build_model` rebuilds a part as an ``nn.Module`` in eval mode (by default the part a
  user deploys: the EMA generator if any, else the generator, or the classifier);
- :func:`check_controls` refuses a dataset whose controls differ, saying which;
- :func:`describe` gives ``facts info`` its lines (a :class:`FormatError` saying what is wrong
  for a damaged or foreign ``.safetensors``).
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import save
from torch import nn

from facts import __version__
from facts.phonemes.visemes import VISEMES
from facts.toolkit import limits
from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FactsError, FormatError, SchemaVersionError
from facts.toolkit.json_input import ANY, Bool, List, Map, Nullable, Num, Obj, Str, check, loads

from .networks import NETWORK_KINDS, SOURCE_POOLS, NetSpec, build_network

SCHEMA = "facts.checkpoint"
VERSION = 2
KNOWN_VERSIONS: tuple[int, ...] = (1, 2)
MODEL_KINDS: tuple[str, ...] = ("viseme", "style", "stargan")
_DEFAULT_PART = {"viseme": ("viseme",), "style": ("style",), "stargan": ("generator_ema", "generator")}

# Header fields as this build reads them (versions 1 and 2). Sizes only need to be whole and
# positive here: what they would allocate is bounded when the spec is made (NetSpec).
_COUNT, _SIZE = Num(0, whole=True), Num(1, whole=True)
_FLOAT32 = float(np.finfo(np.float32).max)
_VALUES = List(Num(-_FLOAT32, _FLOAT32))
_NET_FIELDS: dict[str, Any] = {
    "kind": Str(choices=NETWORK_KINDS), "n_controls": _SIZE, "hidden": _SIZE, "enc_blocks": _COUNT,
    "dec_blocks": _COUNT,
}
_NET_OPTIONAL: dict[str, Any] = {
    "axis_sizes": List(_SIZE), "dropout": Num(0, 1), "leaky_slope": Num(0), "n_visemes": _SIZE,
    "viseme_lookahead": _COUNT, "extra": Map(),
}
_READER = Obj({"spec": Obj(_NET_FIELDS, _NET_OPTIONAL), "index": List(_COUNT), "scale": _VALUES,
               "shift": _VALUES, "columns": List(_COUNT)})
_GENERATOR = Obj(optional={
    **{key: Bool() for key in ("style_to_output", "style_scale", "style_combos", "source_detach", "zero_out",
                               "viseme_causal")},
    "source_pool": Str(choices=SOURCE_POOLS), "affine_group": List(_COUNT), "affine_pivot": _VALUES,
    "viseme_path": Nullable(_READER), "viseme_context": _COUNT, "viseme_map_hidden": _COUNT,
})
HEADER_SPEC = Obj({
    "kind": Str(choices=MODEL_KINDS),
    "step": _COUNT,
    "parts": Map(Obj(_NET_FIELDS, {**_NET_OPTIONAL, "generator": _GENERATOR})),
    "data": Obj({
        "controls": List(Str(), min_len=1, unique=True), "rig": Str(),
        "fps": Num(0, limits.MAX_FPS, above=True),
        "style_axes": List(List(ANY, min_len=2, max_len=2)),
        "mean": _VALUES, "std": List(Num(0, _FLOAT32, above=True)), "min": _VALUES, "max": _VALUES,
        "dataset_fingerprint": Str(empty=True),
    }, optional={"visemes": List(Str())}),
}, optional={
    "config": Map(), "metrics": Map(Num(finite=False)), "tensors_sha256": Str(), "facts_version": Str(empty=True),
    "git_commit": Nullable(Str()), "created": Str(empty=True),
})
"""What a checkpoint header must hold (:func:`read_header` checks it once schema and version are known)."""


@dataclass(frozen=True)
class DataInfo:
    """What a model must know about the data it was trained on."""

    controls: tuple[str, ...]
    rig: str
    fps: float
    style_axes: tuple[tuple[str, tuple[str, ...]], ...]
    mean: np.ndarray
    std: np.ndarray
    minimum: np.ndarray
    maximum: np.ndarray
    fingerprint: str

    def to_json(self) -> dict[str, Any]:
        """JSON-ready fields (float32 arrays as exact float lists)."""
        return {
            "controls": list(self.controls),
            "rig": self.rig,
            "fps": float(self.fps),
            "style_axes": [[name, list(labels)] for name, labels in self.style_axes],
            "mean": [float(v) for v in self.mean],
            "std": [float(v) for v in self.std],
            "min": [float(v) for v in self.minimum],
            "max": [float(v) for v in self.maximum],
            "visemes": list(VISEMES),
            "dataset_fingerprint": self.fingerprint,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "DataInfo":
        """Inverse of :meth:`to_json`."""
        f32 = lambda k: np.asarray(d[k], dtype=np.float32)  # noqa: E731
        return cls(
            controls=tuple(d["controls"]),
            rig=str(d["rig"]),
            fps=float(d["fps"]),
            style_axes=tuple((str(n), tuple(str(x) for x in labels)) for n, labels in d["style_axes"]),
            mean=f32("mean"),
            std=f32("std"),
            minimum=f32("min"),
            maximum=f32("max"),
            fingerprint=str(d["dataset_fingerprint"]),
        )

    @property
    def axis_sizes(self) -> tuple[int, ...]:
        """Number of labels per style axis."""
        return tuple(len(labels) for _, labels in self.style_axes)


@dataclass(frozen=True)
class Checkpoint:
    """A loaded checkpoint: header fields, per-part specs and the weights (CPU tensors)."""

    path: Path
    kind: str
    step: int
    specs: dict[str, NetSpec]
    data: DataInfo
    config: dict[str, Any]
    metrics: dict[str, float]
    header: dict[str, Any]
    tensors: dict[str, torch.Tensor]

    def state_dict(self, part: str) -> dict[str, torch.Tensor]:
        """The weights of ``part`` with the part prefix removed."""
        if part not in self.specs:
            raise FactsError(f"{self.path}: no part {part!r} in this {self.kind} checkpoint "
                             f"(it has: {', '.join(self.specs)})")
        prefix = part + "."
        return {k[len(prefix):]: v for k, v in self.tensors.items() if k.startswith(prefix)}

    def default_part(self) -> str:
        """The part a user deploys: the (EMA) generator, or the classifier itself."""
        for part in _DEFAULT_PART[self.kind]:
            if part in self.specs:
                return part
        raise FactsError(f"{self.path}: {self.kind} checkpoint without a deployable network")


#: Version 1 ``extra`` options of networks trained with a config key removed since.
_REMOVED_V1_OPTIONS = {"code_after_gru": "net.code_after_gru", "input_gain": "net.viseme_other_gain"}


class _RemovedOption(ValueError):
    """A version 1 network that used an option which no longer exists."""


def spec_from_json(d: dict[str, Any], version: int = VERSION) -> NetSpec:
    """A part's :class:`NetSpec` from a header of ``version`` (1: the options in ``extra``).

    Raises :class:`ValueError` for a spec that does not describe a network.
    """
    if version >= 2:
        return NetSpec.from_json(d)
    d = dict(d)
    extra = dict(d.pop("extra", None) or {})
    for option, key in _REMOVED_V1_OPTIONS.items():
        if extra.pop(option, False) not in (False, None):
            raise _RemovedOption(f"this {d.get('kind')} network was trained with {key}, which was removed "
                                 "(it did not help in what was measured); train it again without it")
    if d.get("kind") == "viseme":
        d["viseme_lookahead"] = int(extra.pop("lookahead", 0))
    elif d.get("kind") == "generator":
        d["generator"] = _generator_options_v1(extra)
    if extra:
        raise ValueError(f"unknown network options: {', '.join(sorted(extra))}")
    return NetSpec.from_json(d)


def _generator_options_v1(extra: dict[str, Any]) -> dict[str, Any]:
    """The ``GeneratorOptions`` JSON of a version 1 generator's ``extra`` (its keys popped); as
    version 1's network did, the style options count only with ``style_to_output``."""
    styled = bool(extra.pop("style_to_output", False))
    options: dict[str, Any] = {"style_to_output": styled}
    for key in ("style_scale", "style_combos", "source_detach"):
        options[key] = styled and bool(extra.pop(key, False))
    pool = str(extra.pop("source_pool", "frame"))
    options["source_pool"] = pool if styled else "frame"
    options["zero_out"] = bool(extra.pop("zero_out", False))
    options["affine_group"] = list(extra.pop("affine_columns", ()))
    options["affine_pivot"] = list(extra.pop("affine_rest", None) or ())
    path = extra.pop("viseme_path", None)
    if path is not None:
        path = dict(path)
        options["viseme_context"] = int(path.pop("context"))
        options["viseme_causal"] = bool(path.pop("causal", False))
        options["viseme_map_hidden"] = int(path.pop("hidden", 0))
        options["viseme_path"] = {"spec": spec_from_json(path.pop("reader"), 1).to_json(),
                                  **{k: path.pop(k) for k in ("index", "scale", "shift", "columns")}}
        if path:
            raise ValueError(f"unknown viseme_path options: {', '.join(sorted(path))}")
    return options


def _specs(path: Path, header: dict[str, Any]) -> dict[str, NetSpec]:
    """Each part's spec from a checked header (:func:`read_header`)."""
    specs = {}
    for name, s in header["parts"].items():
        try:
            specs[name] = spec_from_json(s, header["version"])
        except _RemovedOption as e:
            raise FactsError(f"{path}: {e}") from None
        except (KeyError, TypeError, ValueError, FactsError) as e:
            # FactsError: a network larger than facts.toolkit.limits allows (a damaged or hostile header).
            raise FormatError(path, f"checkpoint part {name!r}: {e}") from None
    return specs


def git_commit() -> str | None:
    """The source tree's commit, when it is a git checkout and git is installed."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
            capture_output=True, text=True, timeout=5, check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and len(commit) == 40 else None


def tensors_sha256(tensors: dict[str, torch.Tensor]) -> str:
    """Hex SHA-256 over every tensor's name, dtype, shape and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().to("cpu").contiguous()
        h.update(json.dumps([name, str(t.dtype), list(t.shape)]).encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def save_checkpoint(
    path: str | Path,
    kind: str,
    parts: dict[str, nn.Module],
    data: DataInfo,
    config: dict[str, Any],
    step: int,
    metrics: dict[str, float] | None = None,
) -> Path:
    """Write ``parts`` (name -> network with a ``spec``) and the header to ``path`` atomically."""
    if kind not in MODEL_KINDS:
        raise ValueError(f"unknown model kind {kind!r}")
    tensors: dict[str, torch.Tensor] = {}
    specs: dict[str, Any] = {}
    for name, module in parts.items():
        specs[name] = module.spec.to_json()
        for k, v in module.state_dict().items():
            tensors[f"{name}.{k}"] = v.detach().to("cpu").contiguous()
    header = {
        "schema": SCHEMA,
        "version": VERSION,
        "facts_version": __version__,
        "git_commit": git_commit(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "kind": kind,
        "step": int(step),
        "parts": specs,
        "data": data.to_json(),
        "config": config,
        "metrics": {k: float(v) for k, v in (metrics or {}).items()},
        "tensors_sha256": tensors_sha256(tensors),
    }
    path = Path(path)
    blob = save(tensors, metadata={"facts": json.dumps(header)})
    with atomic_file(path) as tmp:
        # Written by Python, not safetensors' own writer, so a full disk is an OSError atomic_file reports.
        tmp.write_bytes(blob)
    return path


def read_header(path: str | Path) -> dict[str, Any]:
    """The JSON header of a checkpoint, checked for schema and version."""
    path = Path(path)
    if not path.is_file():
        raise FactsError(f"{path}: no such checkpoint")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
    except Exception as e:  # safetensors raises its own error types for damaged files
        raise FormatError(path, f"not a safetensors checkpoint ({e})") from None
    if "facts" not in meta:
        raise FormatError(path, "a safetensors file without a facts checkpoint header")
    header = loads(meta["facts"], path, "the checkpoint header", Obj())
    if header.get("schema") != SCHEMA:
        raise FormatError(path, f"schema {header.get('schema')!r} is not {SCHEMA!r}")
    if header.get("version") not in KNOWN_VERSIONS:
        raise SchemaVersionError(path, SCHEMA, header.get("version"), KNOWN_VERSIONS)
    check(header, HEADER_SPEC, path, "the checkpoint header")
    data = header["data"]
    for key in ("mean", "std", "min", "max"):
        if len(data[key]) != len(data["controls"]):
            raise FormatError(path, f"the checkpoint header field 'data.{key}' holds {len(data[key])} values for "
                              f"{len(data['controls'])} controls")
    return header


def read_tensors(path: str | Path, header: dict[str, Any]) -> dict[str, torch.Tensor]:
    """The checkpoint's tensors, checked against ``header``'s content hash and for finiteness."""
    path = Path(path)
    tensors: dict[str, torch.Tensor] = {}
    try:
        with safe_open(str(path), framework="pt") as f:
            for key in f.keys():
                tensors[key] = f.get_tensor(key)
    except Exception as e:  # safetensors raises its own error types for damaged files
        raise FormatError(path, f"damaged checkpoint: cannot read its tensors ({e})") from None
    expected = header.get("tensors_sha256")
    if expected is not None and tensors_sha256(tensors) != expected:
        raise FormatError(path, "damaged checkpoint: its weights differ from the content hash in its header "
                          "(the file was changed or corrupted; use another checkpoint of the run)")
    for key, t in tensors.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise FormatError(path, f"damaged model: tensor {key!r} holds non-finite weights (NaN or infinite); "
                              "the training run diverged or the file is corrupt")
    return tensors


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Read a checkpoint written by :func:`save_checkpoint` (weights on the CPU)."""
    path = Path(path)
    header = read_header(path)
    specs = _specs(path, header)
    try:
        data = DataInfo.from_json(header["data"])
    except (KeyError, TypeError, ValueError) as e:
        raise FormatError(path, f"incomplete checkpoint header: {e}") from None
    tensors = read_tensors(path, header)
    return Checkpoint(
        path=path, kind=header["kind"], step=int(header["step"]), specs=specs, data=data,
        config=header.get("config", {}), metrics=header.get("metrics", {}), header=header, tensors=tensors,
    )


def build_model(ckpt: Checkpoint, part: str | None = None) -> nn.Module:
    """Rebuild ``part`` (default :meth:`Checkpoint.default_part`) with its weights, in eval mode."""
    part = part or ckpt.default_part()
    state = ckpt.state_dict(part)
    try:
        model = build_network(ckpt.specs[part])
    except ValueError as e:
        raise FormatError(ckpt.path, f"checkpoint part {part!r}: {e}") from None
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise FormatError(ckpt.path, f"weights of part {part!r} do not fit its network: {e}") from None
    return model.eval()


def check_controls(ckpt: Checkpoint, controls: tuple[str, ...] | list[str], what: str) -> None:
    """Raise :class:`FactsError` unless ``controls`` equal the checkpoint's, naming the difference."""
    mine, theirs = list(ckpt.data.controls), list(controls)
    if mine == theirs:
        return
    missing = [c for c in mine if c not in theirs]
    extra = [c for c in theirs if c not in mine]
    if missing or extra:
        parts = []
        if missing:
            parts.append(f"missing from {what}: {', '.join(missing[:8])}" + (" ..." if len(missing) > 8 else ""))
        if extra:
            parts.append(f"not in the checkpoint: {', '.join(extra[:8])}" + (" ..." if len(extra) > 8 else ""))
        detail = "; ".join(parts)
    else:
        i = next(i for i, (a, b) in enumerate(zip(mine, theirs)) if a != b)
        detail = f"same controls in another order (column {i}: {mine[i]!r} vs {theirs[i]!r})"
    raise FactsError(f"{ckpt.path}: controls differ from {what} ({detail})")


def describe(path: str | Path) -> list[str]:
    """Lines describing a checkpoint for ``facts info``; :class:`FormatError` saying what is wrong
    with a damaged or foreign file."""
    path = Path(path)
    header = read_header(path)
    read_tensors(path, header)
    d = header.get("data", {})
    lines = [
        f"facts checkpoint (schema {header['schema']} v{header['version']}), kind {header['kind']}, "
        f"step {header.get('step')}",
        f"written by facts {header.get('facts_version')} at {header.get('created')}"
        + (f", commit {header['git_commit'][:12]}" if header.get("git_commit") else ""),
        f"rig {d.get('rig')}: {len(d.get('controls', []))} controls at {d.get('fps')} fps; "
        f"dataset {str(d.get('dataset_fingerprint'))[:16]}",
    ]
    for name, labels in d.get("style_axes", []):
        lines.append(f"style axis {name}: {', '.join(labels)}")
    for name, spec in _specs(path, header).items():
        lines.append(f"part {name}: {spec.kind} network, hidden {spec.hidden}, "
                     f"blocks {spec.enc_blocks}+{spec.dec_blocks}, dropout {spec.dropout}")
        g = spec.generator
        if g.base:
            closures = ("closed lips kept, " + ("one share per take" if g.closure_quantile else "a share per frame")
                        if g.keep_closures else "closed lips not kept")
            over = {"take": "the take's", "control": "each control's"}.get(g.jitter_scope or "")
            jitter = f"{over} jitter kept at transfer ({g.keep_jitter}-frame band)" if over else "jitter as trained"
            speech = "; the speech moved from the take's own moments at transfer" if g.speech_columns else ""
            lines.append(f"  on a statistical base ({g.base}): {closures}{speech}; {jitter}")
        if g.viseme_path is not None:
            frames = (f"the {2 * g.viseme_context} frames before each frame and itself" if g.viseme_causal
                      else f"+-{g.viseme_context} frames")
            lines.append(f"  viseme path: a frozen V (hidden {g.viseme_path.spec.hidden}) reads the input; "
                         f"{len(g.viseme_path.columns)} controls shift with its visemes, {frames}, "
                         + (f"a linear map and an MLP correction of width {g.viseme_map_hidden} "
                            if g.viseme_map_hidden else "a linear map ")
                         + ("(causal: streams)" if g.viseme_causal else "(offline only: no --streaming export)"))
    if header.get("metrics"):
        lines.append("metrics: " + ", ".join(f"{k} {v:.4g}" for k, v in sorted(header["metrics"].items())))
    return lines


def frozen_classifier(net: nn.Module, device: Any) -> nn.Module:
    """``net`` on ``device``, in eval mode, with no parameter needing a gradient: a fixed judge
    that G's gradient still flows through."""
    net = net.to(device).eval()
    for p in net.parameters():
        p.requires_grad_(False)
    for m in net.modules():
        # cuDNN refuses to backpropagate through an RNN in eval mode, and the mouth loss sends
        # G's gradient through V. A one-layer GRU has no dropout, so train mode is the same maths.
        if isinstance(m, nn.RNNBase):
            m.train()
    return net
