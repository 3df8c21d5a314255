"""The paper's four networks (Section 2.1): generator G, discriminator D, viseme classifier V
and the measuring style classifier E.

All share one shape: a per-frame encoder (linear to ``hidden``, then residual MLP blocks), a
single-layer GRU over time (:class:`facts.train.gru.GRU`), and a per-frame decoder (residual
blocks) followed by linear heads. Dropout (``dropout``, 0.4 in the paper) follows every
layer except the GRU and the output heads. They run on any sequence length.

- :class:`Generator` ``G(x, s', h0=None) -> (y, h_n)``: the style code ``s' [B, C]`` is
  repeated over time and concatenated to ``x``; ``y = x + decoder(...)`` (the skip connection).
  Its departures from the paper, all off by default, are the fields of
  :class:`GeneratorOptions` (``NetSpec.generator``), each named as its ``net.*`` config key:

  - ``style_to_output``: the style also reaches the output layer: a per-frame head recognises
    the source style from the trunk's features (``q``, per-axis softmax) and the output adds
    ``B (s' - q)``, a learned shift per style label (``B``: one vector of controls per label).
    Sending a take to its own style adds nothing and the cycle's two shifts cancel, so a
    per-style offset is easy from the first step; the trunk's change ``decoder(...)`` then
    carries what an offset cannot.
  - ``style_scale`` (with ``style_to_output``): each label also has a log-gain vector ``A``:
    ``y = B s' + exp(A (s' - q)) * (x - B q) + decoder(...)`` (the exponent clamped to
    [-1, 1]), per-control moment matching between the recognised source style and the target
    as the starting point.
  - ``style_combos`` (with ``style_to_output``): ``B`` and ``A`` have one vector per
    *combination* of labels (:func:`combination_code`, the outer product of the axes' codes)
    instead of one per label, so an actor's sadness can differ from another's: started from
    each combination's moments this is exactly per-control moment matching between the
    styles' training moments.
  - ``zero_out``: the trunk's output layer starts at zero, so G starts as its skip connection
    (and style path) alone instead of adding the random trunk's change.
  - ``source_detach`` (with ``style_to_output``): the output path uses ``q`` without its
    gradient: only the source-style cross-entropy trains the recognition, so G's other terms
    cannot use ``q`` as a second style knob (the forward pass is unchanged).
  - ``source_pool = "sequence"`` (with ``style_to_output``): the source logits are averaged
    over the whole input before the softmax, so one source estimate (one shift and gain) holds
    for a whole take: the map from input to output is then affine per control and keeps the
    speech's motion exactly; such a G sees the whole take at once (no streaming chunks).
  - ``affine_group`` (columns): controls the trunk's residual ``decoder(...)`` does not reach:
    they keep only the skip connection (and the per-label shift and gain), so their motion
    passes through. With ``affine_pivot`` (their rest pose, normalised; needs ``style_scale``)
    those controls are only scaled, about the rest pose: ``y = r + exp(A (s' - q)) * (x - r)``.
  - ``viseme_path`` (a :class:`VisemeReader`; needs ``style_combos``;
    :mod:`facts.train.viseme_path`): the shift also depends on the visemes a frozen copy of V
    reads in the input: per combination, a linear map of V's probabilities over
    ``viseme_context`` frames around each frame to a group of controls (the mouth; with
    ``viseme_map_hidden`` a shared MLP with a head per combination), so the path starts as
    viseme-conditioned moment matching; such a G reads frames ahead (no streaming), unless
    ``viseme_causal`` (a causal V; smoothing and context end at each frame): it then streams
    with a state of :attr:`Generator.state_size` numbers per take, its GRU state, V's and the
    last probabilities the features read.
- :class:`Discriminator` ``D(x) -> (critic [B], style_logits [B, C])``: no style input, no
  skip; both heads read the decoder features averaged over time (mean pooling), so one score
  and one set of per-axis logits per window.
- :class:`VisemeClassifier` ``V(x, h0=None) -> (logits [B, T, 16], h_n)``: per-frame logits,
  reading ``NetSpec.viseme_lookahead`` frames ahead (0, the paper's, by default).
- :class:`StyleClassifier` ``E(x) -> style_logits [B, C]``: D's shape without the critic,
  trained only on real data to measure transfer.

Style logits concatenate the axes in dataset order; :func:`split_axes` cuts them per axis.
:class:`NetSpec` holds every hyperparameter needed to rebuild a network
(:func:`build_network`); checkpoints store it (:meth:`NetSpec.to_json`).
:func:`parameter_count` counts a spec's parameters without building it, and a spec larger than
:func:`facts.toolkit.limits.check_network_size` allows is refused when it is made. Raises
:class:`ValueError` on a bad spec, :class:`~facts.toolkit.errors.FactsError` on one too large.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import torch
from torch import nn

from facts.phonemes.visemes import N_VISEMES
from facts.toolkit import limits

from .gru import GRU
from .layers import Dropout, LeakyReLU
from .statistics_path import ClosureKeeper, MomentBase, box_smooth, combination_code, keep_jitter, still_share
from .viseme_path import VisemeMap, causal_features_from, context_features, history_frames, smooth_probs

NETWORK_KINDS: tuple[str, ...] = ("generator", "discriminator", "viseme", "style")
#: How G's source-style head pools over time: per ``frame`` (causal, streams) or over the ``sequence``.
SOURCE_POOLS: tuple[str, ...] = ("frame", "sequence")
#: What G may start from: nothing (the paper's skip connection) or per-control ``moments`` matching.
BASES: tuple[str, ...] = ("", "moments")


def _check_keys(d: dict[str, Any], cls: type, what: str) -> None:
    unknown = set(d) - {f.name for f in fields(cls)}
    if unknown:
        raise ValueError(f"unknown {what}: {', '.join(sorted(unknown))}")


@dataclass(frozen=True)
class VisemeReader:
    """``net.viseme_path`` resolved on a dataset: the frozen viseme classifier V a generator
    carries (its spec; its weights are G's ``reader.*``), how V reads G's normalised controls
    ``x`` (``V(x[..., index] * scale + shift)``) and ``columns``, the path group's controls,
    which V's visemes shift."""

    spec: NetSpec
    index: tuple[int, ...]
    scale: tuple[float, ...]
    shift: tuple[float, ...]
    columns: tuple[int, ...]

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (:meth:`from_json` reverses it)."""
        return {"spec": self.spec.to_json(), "index": list(self.index), "scale": list(self.scale),
                "shift": list(self.shift), "columns": list(self.columns)}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> VisemeReader:
        """Rebuild from :meth:`to_json` output; unknown keys are a :class:`ValueError`."""
        _check_keys(d, cls, "viseme_path fields")
        return cls(spec=NetSpec.from_json(d["spec"]), index=tuple(int(i) for i in d["index"]),
                   scale=tuple(float(v) for v in d["scale"]), shift=tuple(float(v) for v in d["shift"]),
                   columns=tuple(int(c) for c in d["columns"]))


@dataclass(frozen=True)
class GeneratorOptions:
    """G's departures from the paper (see the module doc), each field named as its ``net.*``
    key in the training configuration and holding what that key resolves to on the dataset
    (a control group becomes its columns); the defaults are the paper's G. Options that need
    another, or values out of range, are a :class:`ValueError`."""

    style_to_output: bool = False
    style_scale: bool = False
    style_combos: bool = False
    source_pool: str = "frame"
    source_detach: bool = False
    zero_out: bool = False
    affine_group: tuple[int, ...] = ()
    """The columns of ``net.affine_group``'s controls, which the trunk's residual does not reach."""
    affine_pivot: tuple[float, ...] = ()
    """With ``net.affine_pivot = rest``: the rest pose (raw 0, normalised) of each ``affine_group``
    column, which its gain scales about; empty (``mean``): the style path's shift and gain."""
    viseme_path: VisemeReader | None = None
    viseme_context: int = 4
    viseme_causal: bool = False
    viseme_map_hidden: int = 0
    base: str = ""
    """``moments``: G is told the source style too and adds a learned residual to per-control moment
    matching between the two styles (:mod:`facts.train.statistics_path`); empty: the paper's G."""
    residual_window: int = 1
    """With ``base``: frames the residual is averaged over (5 at 60 fps)."""
    still_only: bool = False
    """With ``base``: the residual reaches only controls still in the input (``net.still_only``)."""
    still_below: float = 1e-4
    """With ``still_only``: the raw spread under which a control counts as still (``net.still_below``)."""
    mouth_still_below: float = 0.0
    """With ``still_only``, in evaluation mode only: the raw spread under which a ``mouth_columns``
    control counts as still (``net.mouth_still_below``; 0: ``still_below``)."""
    mouth_columns: tuple[int, ...] = ()
    """The columns ``mouth_still_below`` applies to (the rig's mouth group)."""
    still_group: tuple[int, ...] = ()
    """With ``still_only``: the columns of ``net.still_only_group``'s controls, the only ones the
    stillness gate holds to the statistic where they move (empty: every control)."""
    keep_closures: float = 0.0
    """With ``base``: ``net.keep_closures`` on, as the frames a closure correction fades over (0: off)."""
    closure_quantile: float = 0.0
    """With ``keep_closures``: one closure share for the whole take, this quantile of the shares its
    closed frames need (``net.closure_quantile``; 0: a share per frame)."""
    closure_columns: tuple[int, ...] = ()
    """With ``keep_closures``: the columns of ``net.closure_group``'s controls, the only ones blended
    back toward the input (empty: every lip-gap control)."""
    keep_jitter: int = 0
    """With ``base``, in evaluation mode only (``facts transfer``, the ONNX export): the frames of the
    binomial smoothing whose remainder, the fast band, is scaled over the take so the jitter is the
    input's (:func:`facts.train.statistics_path.keep_jitter`; ``net.keep_jitter``; 0: off)."""
    jitter_weights: tuple[float, ...] = ()
    """With ``keep_jitter``: each control's raw units per normalised unit (the dataset's std), for one
    gain over the whole take in raw units (``net.jitter_scope = "take"``); empty: a gain per control
    (``"control"``, and every generator saved before the scope existed)."""
    speech_columns: tuple[int, ...] = ()
    """With ``base``, in evaluation mode only: the columns (the rig's ``speech`` group,
    ``net.speech_from_take``) whose output is the take moved from its own moments to the target
    style's (:meth:`facts.train.statistics_path.MomentBase.from_take`); empty: off."""
    mouth_gain_floor: float = 0.0
    """With ``base``: the least gain the base's moment matching gives a ``gain_floor_columns`` control
    (``net.mouth_gain_floor``; 0: moment matching's own gain)."""
    gain_floor_columns: tuple[int, ...] = ()
    """The columns ``mouth_gain_floor`` applies to (the rig's ``speech`` group)."""

    def __post_init__(self) -> None:
        if self.source_pool not in SOURCE_POOLS:
            raise ValueError(f"unknown source_pool {self.source_pool!r}; known: {', '.join(SOURCE_POOLS)}")
        if self.base not in BASES:
            raise ValueError(f"unknown base {self.base!r}; known: moments, or empty")
        if self.base and (self.style_to_output or self.viseme_path is not None or self.affine_group):
            raise ValueError("the generator option base replaces the style path: it excludes style_to_output, "
                             "viseme_path and affine_group")
        if self.still_group and not self.still_only:
            raise ValueError("the generator option still_group narrows still_only: it needs still_only")
        if bool(self.mouth_columns) != (self.mouth_still_below > 0) or (self.mouth_columns and not self.still_only):
            raise ValueError("the generator options mouth_still_below (> 0) and mouth_columns go together, "
                             "with still_only")
        if not 0.0 <= self.closure_quantile <= 1.0 or (self.closure_quantile > 0 and not self.keep_closures > 0):
            raise ValueError("the generator option closure_quantile is in [0, 1] and needs keep_closures")
        if self.closure_columns and not self.keep_closures > 0:
            raise ValueError("the generator option closure_columns narrows keep_closures: it needs keep_closures")
        if bool(self.gain_floor_columns) != (self.mouth_gain_floor > 0):
            raise ValueError("the generator options mouth_gain_floor (> 0) and gain_floor_columns go together")
        for option, on in (("still_only", self.still_only), ("keep_closures", self.keep_closures > 0),
                           ("mouth_gain_floor", self.mouth_gain_floor > 0),
                           ("keep_jitter", self.keep_jitter > 0),
                           ("speech_columns", bool(self.speech_columns)),
                           ("residual_window", self.residual_window != 1)):
            if on and not self.base:
                raise ValueError(f"the generator option {option} needs base")
        needs = [("style_scale", self.style_scale, "style_to_output", self.style_to_output),
                 ("style_combos", self.style_combos, "style_to_output", self.style_to_output),
                 ("source_detach", self.source_detach, "style_to_output", self.style_to_output),
                 ("source_pool = sequence", self.source_pool != "frame", "style_to_output", self.style_to_output),
                 ("affine_pivot", bool(self.affine_pivot), "style_scale", self.style_scale),
                 ("viseme_path", self.viseme_path is not None, "style_combos and style_scale",
                  self.style_combos and self.style_scale),
                 ("viseme_causal", self.viseme_causal, "viseme_path", self.viseme_path is not None),
                 ("viseme_map_hidden", bool(self.viseme_map_hidden), "viseme_path", self.viseme_path is not None),
                 ("viseme_context", self.viseme_context != 4, "viseme_path", self.viseme_path is not None)]
        for option, on, needed, present in needs:
            if on and not present:
                raise ValueError(f"the generator option {option} needs {needed}")
        if self.affine_pivot and len(self.affine_pivot) != len(self.affine_group):
            raise ValueError(f"affine_pivot has {len(self.affine_pivot)} rest values for "
                             f"{len(self.affine_group)} affine_group columns")
        if not self.still_below > 0:
            raise ValueError(f"still_below must be a spread > 0, got {self.still_below}")
        if self.keep_jitter and (self.keep_jitter < 3 or self.keep_jitter % 2 == 0):
            raise ValueError(f"keep_jitter is 0 or an odd number of frames >= 3, got {self.keep_jitter}")
        if self.jitter_weights and not self.keep_jitter:
            raise ValueError("the generator option jitter_weights sets keep_jitter's scope: it needs keep_jitter")
        if self.jitter_weights and not all(w > 0 for w in self.jitter_weights):
            raise ValueError("jitter_weights are each control's raw units per normalised unit, all > 0")
        if self.viseme_context < 0:
            raise ValueError(f"viseme_context must be >= 0 frames, got {self.viseme_context}")
        if self.viseme_map_hidden < 0:
            raise ValueError(f"viseme_map_hidden must be >= 0 (0: a linear map), got {self.viseme_map_hidden}")
        if self.viseme_causal and self.viseme_path is not None and self.viseme_path.spec.viseme_lookahead:
            raise ValueError("a causal viseme path needs a causal viseme reader (lookahead 0)")

    @property
    def jitter_scope(self) -> str | None:
        """Over what ``keep_jitter`` keeps the input's jitter: ``take`` (with ``jitter_weights``),
        ``control``, or None when it is off."""
        if not self.keep_jitter:
            return None
        return "take" if self.jitter_weights else "control"

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (:meth:`from_json` reverses it)."""
        d: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        d["affine_group"], d["affine_pivot"] = list(self.affine_group), list(self.affine_pivot)
        d["still_group"] = list(self.still_group)
        d["mouth_columns"] = list(self.mouth_columns)
        d["gain_floor_columns"] = list(self.gain_floor_columns)
        d["closure_columns"] = list(self.closure_columns)
        d["jitter_weights"] = list(self.jitter_weights)
        d["speech_columns"] = list(self.speech_columns)
        d["viseme_path"] = None if self.viseme_path is None else self.viseme_path.to_json()
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> GeneratorOptions:
        """Rebuild from :meth:`to_json` output; unknown keys are a :class:`ValueError`."""
        _check_keys(d, cls, "generator options")
        d = dict(d)
        d["affine_group"] = tuple(int(c) for c in d.get("affine_group", ()))
        d["affine_pivot"] = tuple(float(r) for r in d.get("affine_pivot", ()))
        d["still_group"] = tuple(int(c) for c in d.get("still_group", ()))
        d["mouth_columns"] = tuple(int(c) for c in d.get("mouth_columns", ()))
        d["gain_floor_columns"] = tuple(int(c) for c in d.get("gain_floor_columns", ()))
        d["closure_columns"] = tuple(int(c) for c in d.get("closure_columns", ()))
        d["jitter_weights"] = tuple(float(w) for w in d.get("jitter_weights", ()))
        d["speech_columns"] = tuple(int(c) for c in d.get("speech_columns", ()))
        if d.get("viseme_path") is not None:
            d["viseme_path"] = VisemeReader.from_json(d["viseme_path"])
        return cls(**d)


@dataclass(frozen=True)
class NetSpec:
    """Everything needed to rebuild one network (stored in checkpoints as JSON)."""

    kind: str
    n_controls: int
    axis_sizes: tuple[int, ...] = ()
    hidden: int = 256
    enc_blocks: int = 2
    dec_blocks: int = 2
    dropout: float = 0.4
    leaky_slope: float = 0.2
    n_visemes: int = N_VISEMES
    generator: GeneratorOptions = field(default_factory=GeneratorOptions)
    """Kind ``generator`` only: its options (the default: the paper's G)."""
    viseme_lookahead: int = 0
    """Kind ``viseme`` only: ``net.viseme_lookahead``, the frames after a frame that V's output
    at that frame reads (0: the paper's causal V)."""

    def __post_init__(self) -> None:
        if self.kind != "generator" and self.generator != GeneratorOptions():
            raise ValueError(f"a {self.kind} network has no generator options")
        if self.kind != "viseme" and self.viseme_lookahead:
            raise ValueError(f"a {self.kind} network has no viseme_lookahead")
        subject = (f"hidden {self.hidden}, enc_blocks {self.enc_blocks}, dec_blocks {self.dec_blocks}, "
                   f"n_controls {self.n_controls}")
        if self.axis_sizes:
            sizes = str(list(self.axis_sizes))
            subject += f", axis_sizes {sizes if len(sizes) <= 40 else sizes[:36] + ' ...]'}"
        if self.generator.viseme_map_hidden:
            subject += f", viseme_map_hidden {self.generator.viseme_map_hidden}"
        limits.check_network_size(parameter_count(self), self.enc_blocks + self.dec_blocks, subject)

    @property
    def n_styles(self) -> int:
        """C, the length of the concatenated style code."""
        return int(sum(self.axis_sizes))

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (:meth:`from_json` reverses it); the options only for their kind."""
        d: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)
                             if f.name not in ("generator", "viseme_lookahead")}
        d["axis_sizes"] = list(self.axis_sizes)
        if self.kind == "generator":
            d["generator"] = self.generator.to_json()
        if self.kind == "viseme":
            d["viseme_lookahead"] = self.viseme_lookahead
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> NetSpec:
        """Rebuild from :meth:`to_json` output; unknown keys are a :class:`ValueError`."""
        _check_keys(d, cls, "network hyperparameters")
        d = dict(d)
        d["axis_sizes"] = tuple(int(a) for a in d.get("axis_sizes", ()))
        if "generator" in d:
            d["generator"] = GeneratorOptions.from_json(d["generator"])
        return cls(**d)


class ResidualBlock(nn.Module):
    """``act(h + drop(W2 drop(act(W1 h))))``: two linear layers, each followed by dropout."""

    def __init__(self, width: int, dropout: float, slope: float) -> None:
        super().__init__()
        self.fc1 = nn.Linear(width, width)
        self.fc2 = nn.Linear(width, width)
        self.drop = Dropout(dropout)
        self.act = LeakyReLU(slope)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        z = self.drop(self.act(self.fc1(h)))
        z = self.drop(self.fc2(z))
        return self.act(h + z)


class Trunk(nn.Module):
    """Encoder -> GRU -> decoder, per frame in and out: ``[B, T, in] -> [B, T, hidden]``."""

    def __init__(self, in_features: int, spec: NetSpec) -> None:
        super().__init__()
        if spec.hidden < 1 or spec.enc_blocks < 0 or spec.dec_blocks < 0:
            raise ValueError(f"bad network size: hidden {spec.hidden}, blocks {spec.enc_blocks}/{spec.dec_blocks}")
        if not 0.0 <= spec.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {spec.dropout}")
        h, p, a = spec.hidden, spec.dropout, spec.leaky_slope
        self.inp = nn.Sequential(nn.Linear(in_features, h), LeakyReLU(a), Dropout(p))
        self.encoder = nn.Sequential(*[ResidualBlock(h, p, a) for _ in range(spec.enc_blocks)])
        self.gru = GRU(h, h)
        self.decoder = nn.Sequential(*[ResidualBlock(h, p, a) for _ in range(spec.dec_blocks)])

    def forward(
        self, x: torch.Tensor, h0: torch.Tensor | None = None, gru_mode: str | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.encoder(self.inp(x))
        z, h_n = self.gru(z, h0, gru_mode)
        return self.decoder(z), h_n


def _check_input(x: torch.Tensor, n: int, what: str) -> None:
    if x.dim() != 3 or x.shape[-1] != n:
        raise ValueError(f"{what} expects [batch, time, {n}] controls, got shape {tuple(x.shape)}")


def _column_mask(n: int, columns: tuple[int, ...]) -> torch.Tensor | None:
    """A boolean mask ``[n]``, True at ``columns``; None for no columns."""
    if not columns:
        return None
    mask = torch.zeros(n, dtype=torch.bool)
    mask[list(columns)] = True
    return mask


class Generator(nn.Module):
    """G(x, s'): style-conditioned sequence-to-sequence mapping with a skip connection; the paper's
    G plus the parts :class:`GeneratorOptions` switches on (see the module doc)."""

    def __init__(self, spec: NetSpec) -> None:
        super().__init__()
        if spec.n_styles < 1:
            raise ValueError("the generator needs at least one style code entry")
        self.spec = spec
        self.options = options = spec.generator
        n, c = spec.n_controls, spec.n_styles
        # With a base the trunk reads the input, the base and both codes.
        self.trunk = Trunk(2 * n + 2 * c if options.base else n + c, spec)
        self.out = nn.Linear(spec.hidden, spec.n_controls)
        self.base: MomentBase | None = None
        if options.base:
            floor = [0.0] * n
            for column in options.gain_floor_columns:
                floor[column] = options.mouth_gain_floor
            self.base = MomentBase(n, spec.axis_sizes, tuple(floor))
        self.closures: ClosureKeeper | None = None
        if options.keep_closures:
            self.closures = ClosureKeeper(n, options.keep_closures, options.closure_quantile, options.closure_columns)
        # Raw spread per normalised unit (the dataset's std), set by the trainer: stillness is read in raw units.
        self.register_buffer("raw_std", torch.ones(n) if options.still_only else None)
        # Column masks derived from the options, so not kept in checkpoints: where the stillness gate
        # applies (net.still_only_group; elsewhere the residual is free of it), and where
        # net.mouth_still_below reads stillness instead of still_below.
        self.register_buffer("still_gated", _column_mask(n, options.still_group), persistent=False)
        self.register_buffer("mouth_gate", _column_mask(n, options.mouth_columns), persistent=False)
        self.register_buffer("speech_gate", _column_mask(n, options.speech_columns), persistent=False)
        weights = torch.tensor(options.jitter_weights, dtype=torch.float32) if options.jitter_weights else None
        if weights is not None and len(weights) != n:
            raise ValueError(f"jitter_weights has {len(weights)} numbers for {n} controls")
        self.register_buffer("jitter_weights", weights, persistent=False)
        if options.zero_out or options.base:
            # The trunk then adds nothing at the start: G begins as the skip (or its style path) alone.
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)
        self.style_to_output = options.style_to_output
        self.needs_source = bool(options.base)
        """Whether the style input is ``[source code, target code]`` (``2 C`` wide) rather than the target's."""
        if self.style_to_output:
            self._build_style_path()
        self._build_affine_group()
        self.source_pool = options.source_pool
        self.reader: VisemeClassifier | None = None
        self.viseme_causal = False
        self.state_size = spec.hidden
        """Numbers of streaming state per take (``h0 [1, B, state_size]``): the GRU's, and with a
        causal viseme path also V's GRU state, its last probabilities and a started flag."""
        if options.viseme_path is not None:
            self._build_viseme_path(options.viseme_path)

    def _build_style_path(self) -> None:
        """``style_to_output``: the source-style head, the shift ``B`` and with ``style_scale`` the log-gain ``A``."""
        spec, options = self.spec, self.options
        self.recognise = nn.Linear(spec.hidden, spec.n_styles)
        # Zero-initialised (the trainer may set it from the data): the network starts as the paper's.
        # Drawn per label even when style_combos replaces it: the draw advances the seeded RNG that
        # every later layer (and D after G) is initialised from.
        self.style_shift = nn.Linear(spec.n_styles, spec.n_controls, bias=False)
        nn.init.zeros_(self.style_shift.weight)
        if options.style_combos:
            self.style_shift = nn.Linear(n_combinations(spec.axis_sizes), spec.n_controls, bias=False)
            nn.init.zeros_(self.style_shift.weight)
        if options.style_scale:
            self.style_log_gain = nn.Linear(self.style_shift.in_features, spec.n_controls, bias=False)
            nn.init.zeros_(self.style_log_gain.weight)

    def _build_affine_group(self) -> None:
        """``affine_group`` and ``affine_pivot`` as buffers (not persistent: rebuilt from the spec)."""
        n, options = self.spec.n_controls, self.options
        affine = list(options.affine_group)
        if any(not 0 <= c < n for c in affine):
            raise ValueError(f"affine_group columns {affine} outside the {n} controls")
        # Columns the trunk's residual does not reach.
        mask = torch.ones(n)
        mask[affine] = 0.0
        self.register_buffer("residual_mask", mask if affine else None, persistent=False)
        # The rest pose (normalised) of the affine columns, which their gain scales about.
        pivot = None
        if options.affine_pivot:
            pivot = torch.zeros(n)
            pivot[affine] = torch.as_tensor(options.affine_pivot, dtype=torch.float32)
        self.register_buffer("affine_pivot", pivot, persistent=False)

    def _build_viseme_path(self, path: VisemeReader) -> None:
        """The frozen viseme reader and the per-combination viseme map (see the module doc)."""
        spec, options = self.spec, self.options
        self.reader = VisemeClassifier(path.spec).eval()
        for p in self.reader.parameters():
            p.requires_grad_(False)
        self.viseme_context = options.viseme_context
        self.viseme_causal = options.viseme_causal
        if self.viseme_causal:
            n_hist = history_frames(self.viseme_context) * path.spec.n_visemes
            self._state_parts = (spec.hidden, path.spec.hidden, n_hist, 1)
            self.state_size = sum(self._state_parts)
        if len(path.index) != path.spec.n_controls or any(not 0 <= i < spec.n_controls for i in path.index):
            raise ValueError("viseme_path index must give a column of G's controls for each control V reads")
        columns = torch.zeros(spec.n_controls)
        columns[list(path.columns)] = 1.0
        # From the spec, not the weights (persistent=False): how V reads G's normalised controls.
        self.register_buffer("reader_index", torch.as_tensor(path.index, dtype=torch.long), persistent=False)
        self.register_buffer("reader_scale", torch.as_tensor(path.scale, dtype=torch.float32), persistent=False)
        self.register_buffer("reader_shift", torch.as_tensor(path.shift, dtype=torch.float32), persistent=False)
        self.register_buffer("viseme_columns", columns, persistent=False)
        features = path.spec.n_visemes * (2 * self.viseme_context + 1)
        outputs = self.style_shift.in_features * spec.n_controls
        self.viseme_map: nn.Module
        if options.viseme_map_hidden:
            self.viseme_map = VisemeMap(features, options.viseme_map_hidden, outputs)
        else:
            self.viseme_map = nn.Linear(features, outputs, bias=False)
            nn.init.zeros_(self.viseme_map.weight)

    def train(self, mode: bool = True) -> "Generator":
        """As :meth:`nn.Module.train`, but the viseme reader stays in eval mode (it is frozen)."""
        super().train(mode)
        if self.reader is not None:
            self.reader.eval()
        return self

    def viseme_features(self, x: torch.Tensor) -> torch.Tensor:
        """The viseme map's input for normalised controls ``x [B, T, N]``: the reader's viseme
        probabilities (smoothed) at each frame and ``viseme_context`` frames either side (causal:
        the ``2 viseme_context`` frames before), without gradient."""
        return self._viseme_stream(x, None)[0]

    def _viseme_stream(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None
                       ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor] | None]:
        """:meth:`viseme_features` of a chunk after a causal path's ``state`` (V's GRU state, the
        probability history ``[B, P, V]``, the started flag ``[B]``; ``None``: a take's start), and
        the reader's next ``(GRU state, history)`` (``None`` for a non-causal path)."""
        if self.reader is None:
            raise ValueError("this generator has no viseme path")
        with torch.no_grad():
            h_v, history, started = state if state is not None else (None, None, None)
            logits, h_v = self.reader(x.index_select(-1, self.reader_index) * self.reader_scale + self.reader_shift,
                                      h_v)
            probs = torch.softmax(logits.float(), dim=-1).to(x.dtype)
            if not self.viseme_causal:
                return context_features(smooth_probs(probs), self.viseme_context), None
            if state is not None:
                # Until a take's first chunk has run (the flag of a zero state is 0), its history
                # is its own first frame repeated, as one pass over the take pads.
                first = probs[:, :1].expand_as(history)
                history = torch.where(started[:, None, None] > 0.5, history, first)
            features, history = causal_features_from(probs, history, self.viseme_context)
        return features, (h_v, history)

    def _split_state(self, h0: torch.Tensor | None
                     ) -> tuple[torch.Tensor | None, tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None]:
        """The streaming state ``h0 [1, B, state_size]`` (or None) -> G's GRU state and, with a
        causal viseme path, the reader's (V's GRU state, probability history, started flag)."""
        if self.reader is not None and not self.viseme_causal and h0 is not None:
            raise ValueError("a generator with a viseme path reads frames ahead; it cannot stream from a state")
        if not self.viseme_causal or h0 is None:
            return h0, None
        if h0.shape[-1] != self.state_size:
            raise ValueError(f"this generator's streaming state has {self.state_size} numbers per take, "
                             f"got {h0.shape[-1]}")
        h, hv, n_hist, _ = self._state_parts
        b = h0.shape[1]
        # Contiguous: cuDNN's GRU refuses a strided initial state.
        g_state = h0[..., :h].contiguous()
        v_state = h0[..., h : h + hv].contiguous()
        history = h0[0, :, h + hv : h + hv + n_hist].reshape(b, -1, self.reader.spec.n_visemes)
        return g_state, (v_state, history, h0[0, :, -1])

    def _join_state(self, g_state: torch.Tensor, reader: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        h_v, history = reader
        b = g_state.shape[1]
        started = torch.ones(1, b, 1, dtype=g_state.dtype, device=g_state.device)
        return torch.cat([g_state, h_v.to(g_state.dtype), history.reshape(1, b, -1).to(g_state.dtype), started], -1)

    def forward(
        self, x: torch.Tensor, style: torch.Tensor, h0: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``x [B, T, N]``, ``style [B, C]`` (one-hot per axis), ``h0 [1, B, S]`` or None
        (``S`` = :attr:`state_size`: the GRU's hidden size, more with a causal viseme path).

        Returns ``(x' [B, T, N], h_n [1, B, S])``; feeding ``h_n`` back as the next chunk's
        ``h0`` streams a long take chunk by chunk with the same result as one pass.
        """
        y, h_n, _ = self.forward_with_source(x, style, h0)
        return y, h_n

    def forward_with_source(
        self, x: torch.Tensor, style: torch.Tensor, h0: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """:meth:`forward` plus the per-frame source-style logits ``[B, T, C]`` (None without
        ``style_to_output``), which training teaches to recognise the input's own style."""
        _check_input(x, self.spec.n_controls, "the generator")
        if self.base is not None:
            return self._forward_on_base(x, style, h0)
        h0, reader_state = self._split_state(h0)
        s = style.to(x.dtype).unsqueeze(1).expand(-1, x.shape[1], -1)
        z, h_n = self.trunk(torch.cat([x, s], dim=-1), h0)
        residual = self.out(z) if self.residual_mask is None else self.out(z) * self.residual_mask
        y = x + residual
        if not self.style_to_output:
            return y, h_n, None
        logits = self._source_logits(z)
        q, s = self._source_and_target(logits, s)
        if not self.options.style_scale:
            return y + self.style_shift(s - q), h_n, logits
        # Bounded to a factor of e either way: a control nearly constant in one style must not explode.
        gain = torch.exp(self.style_log_gain(s - q).clamp(-1.0, 1.0))
        target_mean, source_mean, reader_next = self._style_means(x, s, q, reader_state)
        y = target_mean + gain * (x - source_mean) + residual
        if self.affine_pivot is not None:
            # Scaled about the rest pose and not shifted, a control that rests at 0 (a closed jaw)
            # keeps its closures and stays inside its range, so no clamp cuts its motion.
            about_rest = self.affine_pivot + gain * (x - self.affine_pivot)
            y = torch.where(self.residual_mask > 0, y, about_rest)
        if reader_next is not None:
            h_n = self._join_state(h_n, reader_next)
        return y, h_n, logits

    def start(self, x: torch.Tensor, style: torch.Tensor) -> torch.Tensor:
        """With ``base``: the statistics' transfer G starts from, ``x [B, T, N]`` moved from the
        source code to the target code of ``style [B, 2C]``."""
        if self.base is None:
            raise ValueError("this generator has no base")
        c = self.spec.n_styles
        if style.shape[-1] != 2 * c:
            raise ValueError(f"this generator reads [source code, target code] ({2 * c} numbers), "
                             f"got {style.shape[-1]}")
        return self.base(x, style[:, :c], style[:, c:])

    def _forward_on_base(self, x: torch.Tensor, style: torch.Tensor, h0: torch.Tensor | None
                         ) -> tuple[torch.Tensor, torch.Tensor, None]:
        """``base``: the statistics' transfer plus the trunk's residual (smoothed; with ``still_only``
        on the input's still controls alone, bounded by the target style's spread and without a mean
        of its own), with ``speech_columns`` the speech moved from the take's own moments, with ``keep_jitter``
        the input's jitter given back (over the take or per control), closed lips kept closed."""
        base = self.start(x, style)
        codes = style.to(x.dtype).unsqueeze(1).expand(-1, x.shape[1], -1)
        z, h_n = self.trunk(torch.cat([x, base, codes], dim=-1), h0)
        residual = box_smooth(self.out(z), self.options.residual_window)
        if self.raw_std is not None:
            # Motion for still controls only: within the target style's own spread, about the statistic's level.
            spread = self.base.spread(style[:, self.spec.n_styles:]).unsqueeze(1).to(x.dtype)
            share = still_share(x, self.raw_std, self.options.still_below)
            if self.mouth_gate is not None and not self.training:
                # a take's whole span, not a training window: held in training windows, where the speech
                # is often quiet, the mouth cost G the dynamics judge (measured)
                mouth = still_share(x, self.raw_std, self.options.mouth_still_below)
                share = torch.where(self.mouth_gate, mouth, share)
            if self.still_gated is not None:
                share = torch.where(self.still_gated, share, torch.ones_like(share))
            residual = torch.tanh(residual) * spread * share
            residual = residual - residual.mean(dim=1, keepdim=True)
        y = base + residual
        if self.speech_gate is not None and not self.training:
            # a take's whole span, not a training window: its own level and spread need the whole take
            own = self.base.from_take(x, style[:, :self.spec.n_styles], style[:, self.spec.n_styles:])
            y = torch.where(self.speech_gate, own, y)
        if self.options.keep_jitter and not self.training:
            # a take's whole span, not a training window: a second is too short to read a control's jitter
            y = keep_jitter(x, y, self.options.keep_jitter, self.jitter_weights, (self.base.low, self.base.high))
        if self.closures is not None:
            y = self.closures(x, y)
        return y, h_n, None

    def _source_logits(self, z: torch.Tensor) -> torch.Tensor:
        """The source-style logits ``[B, T, C]`` of the trunk's features (with ``source_pool =
        sequence`` their mean over time on every frame)."""
        logits = self.recognise(z)
        if self.source_pool == "sequence":
            # One source estimate for the whole sequence: a per-frame one wobbles on unseen takes,
            # and the shift B q and gain then wobble with it, adding motion the input never had.
            logits = logits.mean(dim=1, keepdim=True).expand_as(logits)
        return logits

    def _source_and_target(self, logits: torch.Tensor, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The recognised source code ``q`` (from ``logits``) and the target code ``s`` the style
        path reads: per label, or per combination of labels with ``style_combos``."""
        options = self.options
        probs = [torch.softmax(p, dim=-1) for p in split_axes(logits, self.spec.axis_sizes)]
        if options.source_detach:
            probs = [p.detach() for p in probs]
        if options.style_combos:
            return combination_code(probs), combination_code(split_axes(s, self.spec.axis_sizes))
        return torch.cat(probs, dim=-1), s

    def _style_means(self, x: torch.Tensor, s: torch.Tensor, q: torch.Tensor,
                     reader_state: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None
                     ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor] | None]:
        """The target and source styles' means ``B s'`` and ``B q``, plus with a viseme path what
        each style makes of the visemes V reads in ``x``; and the reader's next streaming state."""
        target_mean, source_mean = self.style_shift(s), self.style_shift(q)
        if self.reader is None:
            return target_mean, source_mean, None
        features, reader_next = self._viseme_stream(x, reader_state)
        per_combo = self.viseme_map(features).unflatten(-1, (q.shape[-1], self.spec.n_controls))
        per_combo = per_combo * self.viseme_columns.to(per_combo.dtype)
        target_mean = target_mean + (s.unsqueeze(-1) * per_combo).sum(-2)
        source_mean = source_mean + (q.unsqueeze(-1) * per_combo).sum(-2)
        return target_mean, source_mean, reader_next


class Discriminator(nn.Module):
    """D(x): Wasserstein critic score and per-axis style logits, one of each per window."""

    def __init__(self, spec: NetSpec) -> None:
        super().__init__()
        self.spec = spec
        self.trunk = Trunk(spec.n_controls, spec)
        self.critic = nn.Linear(spec.hidden, 1)
        self.classify = nn.Linear(spec.hidden, max(spec.n_styles, 1))

    def forward(self, x: torch.Tensor, gru_mode: str | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``x [B, T, N]`` -> ``(critic [B], style_logits [B, C])`` (features mean-pooled over time).

        ``gru_mode`` selects the GRU kernel (:mod:`facts.train.gru`); the penalty pass passes
        a twice-differentiable one.
        """
        _check_input(x, self.spec.n_controls, "the discriminator")
        z, _ = self.trunk(x, None, gru_mode)
        pooled = z.mean(dim=1)
        return self.critic(pooled).squeeze(-1), self.classify(pooled)


class VisemeClassifier(nn.Module):
    """V(x): per-frame logits over the 16 visemes.

    ``spec.viseme_lookahead`` (frames, ``k``) lets the output at frame t read the input up to
    t + k (the window's last frame repeated past its end), so a style whose lips lag or lead the
    audio by a few frames reads alike. It lives in the spec, so every user of V applies it; a V
    with lookahead reads whole windows and does not stream.
    """

    def __init__(self, spec: NetSpec) -> None:
        super().__init__()
        self.spec = spec
        self.trunk = Trunk(spec.n_controls, spec)
        self.out = nn.Linear(spec.hidden, spec.n_visemes)
        self.viseme_lookahead = int(spec.viseme_lookahead)
        if self.viseme_lookahead < 0:
            raise ValueError(f"viseme_lookahead must be >= 0 frames, got {self.viseme_lookahead}")

    def forward(self, x: torch.Tensor, h0: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``x [B, T, N]`` -> ``(logits [B, T, 16], h_n [1, B, H])``."""
        _check_input(x, self.spec.n_controls, "the viseme classifier")
        k = self.viseme_lookahead
        if k == 0:
            z, h_n = self.trunk(x, h0)
            return self.out(z), h_n
        if h0 is not None:
            raise ValueError("a viseme classifier with lookahead reads whole windows; it cannot stream from a state")
        z, h_n = self.trunk(torch.cat([x, x[:, -1:].expand(-1, k, -1)], dim=1))
        return self.out(z[:, k:]), h_n


class StyleClassifier(nn.Module):
    """E(x): per-axis style logits for a window (mean-pooled features), for measuring transfer."""

    def __init__(self, spec: NetSpec) -> None:
        super().__init__()
        if spec.n_styles < 1:
            raise ValueError("the style classifier needs at least one style")
        self.spec = spec
        self.trunk = Trunk(spec.n_controls, spec)
        self.classify = nn.Linear(spec.hidden, spec.n_styles)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x [B, T, N]`` -> ``style_logits [B, C]``."""
        _check_input(x, self.spec.n_controls, "the style classifier")
        z, _ = self.trunk(x)
        return self.classify(z.mean(dim=1))


_CLASSES: dict[str, type[nn.Module]] = {
    "generator": Generator,
    "discriminator": Discriminator,
    "viseme": VisemeClassifier,
    "style": StyleClassifier,
}


def build_network(spec: NetSpec) -> nn.Module:
    """A freshly initialised network of ``spec.kind``."""
    try:
        cls = _CLASSES[spec.kind]
    except KeyError:
        raise ValueError(f"unknown network kind {spec.kind!r}; known: {', '.join(NETWORK_KINDS)}") from None
    return cls(spec)


def _linear(n_in: int, n_out: int, bias: bool = True) -> int:
    return n_in * n_out + (n_out if bias else 0)


def trunk_parameters(in_features: int, hidden: int, blocks: int) -> int:
    """Parameters of a :class:`Trunk` reading ``in_features`` with ``blocks`` residual blocks in
    all (encoder and decoder): its input layer, the blocks and the GRU's two gate matrices."""
    h = max(int(hidden), 0)
    return _linear(in_features, h) + max(int(blocks), 0) * 2 * _linear(h, h) + 2 * _linear(h, 3 * h)


def parameter_count(spec: NetSpec) -> int:
    """How many parameters :func:`build_network` of ``spec`` holds, counted from the spec alone
    (no memory is taken), so a hostile size can be refused before anything is allocated; an
    unknown kind counts its trunk."""
    n, h, c = max(spec.n_controls, 0), max(spec.hidden, 0), max(spec.n_styles, 0)
    blocks = spec.enc_blocks + spec.dec_blocks
    if spec.kind == "discriminator":
        return trunk_parameters(n, h, blocks) + _linear(h, 1) + _linear(h, max(c, 1))
    if spec.kind == "viseme":
        return trunk_parameters(n, h, blocks) + _linear(h, spec.n_visemes)
    if spec.kind == "style":
        return trunk_parameters(n, h, blocks) + _linear(h, c)
    if spec.kind != "generator":
        return trunk_parameters(n, h, blocks)
    g = spec.generator
    total = trunk_parameters(n + c, h, blocks) + _linear(h, n)
    codes = n_combinations(spec.axis_sizes) if g.style_combos else c
    if g.style_to_output:
        total += _linear(h, c) + _linear(codes, n, bias=False) * (2 if g.style_scale else 1)
    if g.viseme_path is not None:
        reader = g.viseme_path.spec
        features, outputs = reader.n_visemes * (2 * g.viseme_context + 1), codes * n
        total += parameter_count(reader) + _linear(features, outputs, bias=False)
        if g.viseme_map_hidden:
            m = g.viseme_map_hidden
            total += _linear(features, m) + _linear(m, m) + _linear(m, outputs, bias=False)
    return total


def n_combinations(axis_sizes: tuple[int, ...]) -> int:
    """How many label combinations the axes make (the product of their sizes)."""
    n = 1
    for size in axis_sizes:
        n *= int(size)
    return n


def split_axes(logits: torch.Tensor, axis_sizes: tuple[int, ...]) -> list[torch.Tensor]:
    """Cut concatenated style logits ``[..., C]`` into one tensor per axis."""
    return list(torch.split(logits, list(axis_sizes), dim=-1))

