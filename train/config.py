"""Training configuration: a dataclass schema, TOML files and ``key=value`` overrides.

:func:`load_config` starts from the schema's defaults, applies a TOML file (``tomllib``), then
command-line overrides such as ``optim.lr=3e-4`` or ``loss.mouth=cosine`` (dotted keys; the
value is read as a TOML value, and as a plain string when it is not one, so paths need no
quotes). Unknown keys, values of the wrong type and numbers out of range (a negative rate,
dropout 1) are :class:`ConfigError` naming the key (and the file), and so are network sizes
(``net.hidden``, ``net.*_blocks``) that would build more than
:func:`facts.toolkit.limits.check_network_size` allows. A key that was removed
(:data:`REMOVED_KEYS`) is still read from older files and run directories when it holds the
value it had by default, which is what facts does now; any other value is a ConfigError
saying that the key was removed. :func:`config_to_toml`
writes the merged result back (saved in each run directory); :func:`config_to_dict` gives it
as plain data for checkpoints.

Defaults follow the paper (hidden 256, dropout 0.4, batch 32, T 30, Adam lr 1e-4) and StarGAN
where the paper is silent (lambda_cls 1, lambda_cyc 10, lambda_gp 10, n_critic 5, Adam betas
(0.5, 0.999), linear decay of the learning rate over the last half of training).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from facts.toolkit import limits
from facts.toolkit.errors import FactsError

from .networks import trunk_parameters


class ConfigError(FactsError):
    """A configuration key that does not exist or a value of the wrong type."""


@dataclass
class NetConfig:
    """Network size (Section 3.2: hidden 256, dropout 0.4 after every layer but the GRU)."""

    hidden: int = 256
    enc_blocks: int = 2
    dec_blocks: int = 2
    dropout: float = 0.4
    leaky_slope: float = 0.2
    style_to_output: bool = False
    """The generator's style also reaches its output layer: a learned shift per style label,
    ``B (s' - q(x))`` with ``q`` G's own per-frame recognition of the source style (see
    networks.py); the paper feeds the code at the input only (false)."""
    style_scale: bool = False
    """With ``style_to_output``: each label also scales the controls (a learned log-gain per
    label), so G starts from per-control moment matching between source and target style."""
    viseme_lookahead: int = 0
    """Frames of the future V's output at frame t may read (the paper's V is causal: 0). The
    synthetic styles move the lips a frame or two later or earlier than the audio; a causal V
    then reads the style's timing as a change of viseme."""
    source_pool: str = "frame"
    """With ``style_to_output``: G's recognition of the source style, per ``frame`` (the
    default; streams) or pooled over the whole ``sequence`` (one shift and gain per take, so
    the speech's motion passes through unchanged; offline only: no ``--streaming`` export)."""
    affine_group: str = ""
    """A rig control group (e.g. ``jaw``) that G's trunk residual does not reach: those controls
    keep the input's motion exactly, changed only by the per-label shift and gain with
    ``style_to_output`` (empty: none, the paper's)."""
    affine_pivot: str = "mean"
    """How the per-label gain scales the ``affine_group``'s controls (with ``style_scale``):
    about the source style's ``mean`` with the label's shift (moment matching), or about the
    ``rest`` pose (raw 0, a closed jaw) with no shift, so closures stay closed and no clamp at
    the range's end flattens the motion."""
    viseme_path: str = ""
    """With ``style_combos`` (and ``viseme_checkpoint``): a rig control group (``mouth``) whose
    style shift depends on the visemes V reads in the input: per combination of labels, a linear
    map of V's probabilities around each frame, started from the training split, so G's style
    path is viseme-conditioned moment matching (:mod:`facts.train.viseme_path`; measured on the
    synthetic corpus: paired mouth error 0.0086 against moment matching's 0.0120). G then holds a
    frozen copy of V and reads ``viseme_context`` frames ahead: no ``--streaming`` export (but see
    ``viseme_causal``). Empty: off (the paper's G)."""
    viseme_context: int = 4
    """With ``viseme_path``: frames either side of each frame whose visemes the map reads."""
    viseme_causal: bool = False
    """With ``viseme_path`` and a causal V (trained with ``net.viseme_lookahead = 0``): the map
    reads the ``2 viseme_context`` frames before each frame instead of those around it (and V's
    smoothing ends at the frame), so G reads no later frame and streams (``facts export-onnx
    --streaming``, ``facts live``)."""
    viseme_map_hidden: int = 0
    """With ``viseme_path``: 0, a linear map per combination (ridge fit); ``H`` > 0, that map plus
    an MLP correction (two GELU layers of width ``H`` shared by the combinations, a linear head
    each) fitted with L1 and dropout to what it leaves, kept only as far as it lowers the error on
    held-out training takes (:class:`facts.train.viseme_path.VisemeMap`)."""
    style_combos: bool = False
    """With ``style_to_output``: the shift (and gain) are per combination of labels (e.g. actor x
    emotion) rather than per label, added over the axes (false)."""
    source_detach: bool = False
    """With ``style_to_output``: G's output path uses its recognised source style ``q`` without
    gradient, so only ``loss.lambda_src``'s cross-entropy trains the recognition; otherwise the
    adversarial term also moves ``q`` and uses it as a second style knob (measured: the emotion
    axis recognised at 0.667 on held-out takes with ``style_combos``). False: gradients flow."""
    base: str = ""
    """``moments``: G is told the take's own style as well as the target, starts from per-control
    moment matching between the two styles' training moments (per combination of labels, frozen:
    the map of ``facts transfer --method moments``), and its trunk, reading the input and that
    base, adds a residual (smoothed over 5 frames at 60 fps) trained adversarially: training can
    only add to the statistic (:mod:`facts.train.statistics_path`). Excludes
    ``style_to_output``; offline only (no ``--streaming``). Empty: the paper's G."""
    residual_seconds: float = 5 / 60
    """With ``base``: the centred moving average G's residual is smoothed over, in seconds (5 frames at
    60 fps; rounded to an odd number of frames; 0: not smoothed): the critic cannot be satisfied with
    frame-to-frame noise, and the motion G gives still controls is no jerkier than that."""
    still_only: bool = False
    """With ``base``: G's residual reaches only the controls still in the input (raw spread over the
    take under 1e-4, fading out by 1e-3, the evaluation's "moves"): every control that moves keeps
    the statistic's transfer exactly, and G gives motion only to what the input leaves still, within
    the target style's spread of that control and about the statistic's level (false: the residual
    reaches every control, unbounded)."""
    still_below: float = 1e-4
    """With ``still_only``: the raw spread over a take under which a control counts as still; the
    residual fades out between it and ten times it (the default ends at 1e-3, the evaluation's
    "moves"; 1e-3 also lets G reach controls that barely move)."""
    mouth_still_below: float = 0.0
    """With ``still_only``, at transfer time (evaluation mode, ``facts transfer``, the ONNX export):
    the mouth's controls (lips, jaw, tongue) count as still only up to this raw spread over the take,
    fading out by ten times it (0: ``still_below`` for them too). 1e-4 holds every mouth control that
    moves by the evaluation's measure (1e-3) to the statistic, so the speech keeps the statistic's
    correlation with the input, while ``still_below`` lets G reach other controls that barely move.
    Training windows keep ``still_below`` for the mouth: a second of speech is often quiet, and
    holding it there cost G the dynamics judge. A rig without mouth controls has nothing to hold."""
    still_only_group: str = ""
    """With ``still_only``: a control group (e.g. ``mouth``), the only controls held to the
    statistic where they move; G's residual reaches every other control whether it moves or not
    (within the target style's spread, about the statistic's level). Empty: every control."""
    mouth_gain_floor: float = 0.0
    """With ``base``: the least gain the base's moment matching gives the rig's ``speech`` controls
    (the mouth's articulation: jaw, tongue and the lips' shapes other than smile, frown, dimple,
    stretch, press and corner), so speech the target style's takes barely move keeps that share of
    the input's motion rather than being held still, while the expression shapes stay the style's
    (0: moment matching's own gain, which ``facts transfer --method moments`` uses). A rig without
    speech controls has nothing to floor."""
    keep_jitter: bool = False
    """With ``base``, at transfer time (evaluation mode, ``facts transfer``, the ONNX export): the
    output's fast band (the output minus its binomial smoothing over 5 frames at 60 fps, 3 at 25 or
    30) is scaled over the take, by 0 to 16, so its jitter (mean absolute second difference, read
    after the clip to the training range) is the input's: the style reshapes the slower motion and
    the transfer keeps how crisply the take moves frame to frame. Over what, ``net.jitter_scope``
    says. Costs the motion judges a little (measured on real takes: docs/experiments-log.md).
    Training windows are left alone: a second is too short to read a jitter."""
    jitter_scope: str = "take"
    """With ``keep_jitter``: ``take``, one gain for the whole take, so the take's jitter over all its
    controls in raw units is the input's and each control's share of it stays the style's (a calmer
    emotion's brows stay calmer than its mouth); ``control``, a gain per control, so every control's
    jitter is the input's (a control the input or the output holds still is left as it is), which
    takes more from the motion judges (measured)."""
    speech_from_take: bool = False
    """With ``base``, at transfer time (evaluation mode, ``facts transfer``, the ONNX export): the
    rig's ``speech`` controls (jaw, tongue, the lips' articulation) are moved from the take's own
    mean and spread over the whole take to the target style's, instead of from the source style's
    training moments: a take whose jaw sits lower than the source style's training takes' is not
    clipped still (the mouth keeps speaking), and its speech comes out at the target's level and
    spread. The take's spread counts as at least a quarter of the larger of the two styles'.
    Training windows are left alone: a second is too short to read a take's level."""
    keep_closures: bool = False
    """With ``base``: G's output keeps closed lips closed wherever the input's are (the face mesh's
    lip gap, the evaluation's definition; :mod:`facts.statistics.closure`), inside the network and
    its export."""
    closure_quantile: float = 0.0
    """With ``keep_closures``: in (0, 1], one closure correction for the whole take (in training, the
    window), the share that closes this quantile of its closed frames, so each lip-gap control stays
    an affine function of the input and its transfer (0: a share per frame, every closed frame kept)."""
    closure_group: str = ""
    """With ``keep_closures``: a control group (``speech``: the jaw, the tongue and the lips' opening,
    funnel, pucker and roll) whose controls alone are blended back toward the input to close the
    lips, so the expression shapes (smile, frown, press, stretch) keep the transfer's values
    (empty: every control the lips' gap depends on)."""
    zero_out: bool = False
    """G's output layer (the trunk's change) starts at zero, so G starts as its skip connection
    and style path alone (false: PyTorch's default initialisation, the paper's)."""


@dataclass
class OptimConfig:
    """Adam and the learning-rate schedule (a pure function of the step, see schedule.py)."""

    lr: float = 1e-4
    beta1: float = 0.5
    beta2: float = 0.999
    weight_decay: float = 0.0
    grad_clip: float = 0.0
    """Clip each network's gradient norm to this (0: no clipping)."""
    warmup_steps: int = 0
    decay_start: float = 0.5
    """Fraction of training after which the rate decays linearly to zero (1: never)."""


@dataclass
class LossConfig:
    """Weights of the objective and the mouth term."""

    lambda_cls: float = 1.0
    lambda_cyc: float = 10.0
    lambda_gp: float = 10.0
    lambda_mouth: float = 1.0
    lambda_id: float = 0.0
    """Identity term ``L1(G(x, s), x)`` with the window's own style (StarGAN v1 and CycleGAN use
    one; the paper does not: 0)."""
    lambda_src: float = 1.0
    """With ``net.style_to_output``: weight of the cross-entropy that teaches G's source-style
    head the real windows' labels."""
    mouth: str = "viseme"
    """``viseme`` (the paper), ``cosine`` (NSPVD's mouth loss) or ``none``."""
    viseme_weights: dict[str, float] = field(default_factory=dict)
    """Per-viseme weights by name, e.g. ``{p = 3.0}`` (others weigh 1), in the viseme
    classifier's loss and in the generator's viseme-preserving loss."""
    lambda_motion: float = 0.0
    """Weight of the motion-keeping term (:mod:`facts.train.motion_loss`; not in the paper,
    0: off): keeps the frame-to-frame motion of ``motion_group``, not its level."""
    motion_group: str = "mouth"
    """Rig control group whose motion that term keeps (``mouth``, ``jaw``, ``lips``, ... or ``all``)."""
    viseme_smoothing: float = 0.0
    """Label smoothing of the viseme classifier's targets: ``(1 - e) p + e / 16`` (0: the paper)."""
    lambda_residual: float = 0.0
    """With ``net.base``: weight of ``|G(x, s') - base(x)|``, the residual's size in normalised
    units (0: off; not in the paper)."""
    lambda_jitter: float = 0.0
    """Weight of the output's jitter beyond 1.1 times the input's
    (:func:`facts.train.motion_loss.jitter_hinge`; 0: off; not in the paper)."""
    lambda_closure: float = 0.0
    """Weight of the closure-keeping term (:mod:`facts.train.closure_loss`; not in the paper,
    0: off): input frames whose lips are closed on the face mesh stay closed in the output."""
    closure_gap: float = 0.003
    """Lip gap (mesh units; metres on the bundled ARKit face) under which lips are closed, the
    evaluation's threshold; the term pushes those frames' output under half of it."""


@dataclass
class GanConfig:
    """StarGAN-specific settings."""

    n_critic: int = 5
    """D steps per G step; one training step is one D step. Fewer (e.g. 2) changes the
    objective's balance but makes each G step cheaper (see the README's Benchmarks)."""
    gp_every: int = 1
    """Lazy regularisation: the gradient penalty on every k-th D step only, weighted by k so its
    expected gradient is unchanged (1: every step, the paper). The penalty is about half a D
    step's cost; see bench/bench_vs_naive.py."""
    gp_gru: str = "auto"
    """GRU kernel in the penalty pass: auto, native, unrolled, cudnn_off (see gru.py)."""
    gp_precision: str = "fp32"
    """Precision of the penalty pass: ``fp32`` (autocast off in it, the default) or ``amp``: the
    same bf16 autocast as the rest of the step (with ``precision=bf16`` on the CPU, or on
    CUDA), which lets the CPU's bf16 matrix units run the penalty's double backward too
    (about half a D step); its effect on quality: experiments/objective_options.py."""
    target_axes: list[str] = field(default_factory=list)
    """Style axes the generator learns to change (empty: all)."""
    target_mode: str = "one"
    """``one``: one changed axis per window; ``all``: every listed axis redrawn."""
    ema_decay: float = 0.0
    """Exponential moving average of G's weights (0: off; e.g. 0.999)."""
    critic_reverse: float = 0.0
    """Probability that a window reaches D reversed in time, drawn per window and applied alike to
    the real window, its generated counterpart and their penalty interpolate, in D's and G's steps
    (augmentation against a critic that memorises a few takes; 0: off, the paper)."""
    shift_init: str = "zero"
    """With ``net.style_to_output``: ``zero``, or ``data``: each label's shift starts at the
    training split's mean controls for that label minus the axis's mean over labels (and,
    with ``net.style_scale``, its log-gain at the log of its standard deviations, centred the
    same way)."""
    freeze_style_path: bool = False
    """With ``net.style_to_output``: the output's per-style shift and gain keep their initial
    values (with ``shift_init = "data"``: the training moments, i.e. moment matching) and only
    the trunk and the recognition learn; false (trained with the rest) is the default."""
    diagnostics: bool = False
    """Log, at each G step, the gradient norm of each weighted loss term at G's output
    (``gn_adv``, ``gn_cls``, ``gn_cyc``, ``gn_mouth``, ``gn_id``); costs a few extra backward passes."""


@dataclass
class ValConfig:
    """Validation passes over the validation split."""

    every: int = 500
    max_windows: int = 2048
    """Windows per pass (0: all)."""
    batch_size: int = 256


@dataclass
class CheckpointConfig:
    """When to write checkpoints and which to keep."""

    every: int = 1000
    keep_last: int = 3
    best_metric: str = ""
    """Validation metric for ``best`` (empty: the model kind's default)."""
    best_mode: str = "max"


@dataclass
class LogConfig:
    """Training-metric logging (JSONL always, TensorBoard when installed)."""

    every: int = 50
    tensorboard: bool = True


@dataclass
class TrainConfig:
    """The whole training configuration."""

    seed: int = 0
    device: str = "auto"
    """``auto`` (CUDA, then MPS, then CPU), or a torch device string such as ``cuda:1``."""
    threads: int = 0
    """CPU threads for torch (0: torch's default). On a busy or small machine 1 can be several
    times faster than 2 (see bench/bench_train.py)."""
    steps: int = 0
    """Training steps (0: from ``epochs``)."""
    epochs: float = 100.0
    """Passes over the training windows when ``steps`` is 0 (the paper trains 100)."""
    batch_size: int = 32
    window: int = 30
    """Frames per training window (0: the dataset's)."""
    precision: str = "auto"
    """``auto`` (bf16 autocast on CUDA, fp32 elsewhere), ``bf16`` or ``fp32``."""
    compile: bool = False
    """Wrap the networks in ``torch.compile``."""
    viseme_checkpoint: str = ""
    """Trained viseme classifier, needed by the ``viseme`` mouth loss."""
    style_checkpoint: str = ""
    """Trained style classifier, used to measure transfer in validation."""
    net: NetConfig = field(default_factory=NetConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    gan: GanConfig = field(default_factory=GanConfig)
    val: ValConfig = field(default_factory=ValConfig)
    ckpt: CheckpointConfig = field(default_factory=CheckpointConfig)
    log: LogConfig = field(default_factory=LogConfig)


_CHOICES: dict[str, tuple[str, ...]] = {
    "precision": ("auto", "bf16", "fp32"),
    "loss.mouth": ("viseme", "cosine", "none"),
    "gan.gp_gru": ("auto", "native", "unrolled", "cudnn_off"),
    "gan.gp_precision": ("fp32", "amp"),
    "gan.target_mode": ("one", "all"),
    "gan.shift_init": ("zero", "data"),
    "net.source_pool": ("frame", "sequence"),
    "net.affine_pivot": ("mean", "rest"),
    "net.base": ("", "moments"),
    "net.jitter_scope": ("take", "control"),
    "ckpt.best_mode": ("max", "min"),
}

# Numbers outside these ranges would only fail later, deep inside torch, with a traceback.
_AT_LEAST_0 = (lambda v: v >= 0, "a number >= 0")
_AT_LEAST_1 = (lambda v: v >= 1, "an integer >= 1")
_POSITIVE = (lambda v: v > 0, "a number > 0")
_FRACTION = (lambda v: 0 <= v < 1, "a number in [0, 1)")
_LIMITS: dict[str, tuple[typing.Callable[[float], bool], str]] = {
    "threads": _AT_LEAST_0,
    "net.still_below": _POSITIVE,
    "net.residual_seconds": _AT_LEAST_0,
    "net.mouth_still_below": _AT_LEAST_0,
    "net.mouth_gain_floor": _AT_LEAST_0,
    "net.closure_quantile": (lambda v: 0 <= v <= 1, "a number in [0, 1]"),
    "steps": _AT_LEAST_0,
    "epochs": _POSITIVE,
    "batch_size": _AT_LEAST_1,
    "window": _AT_LEAST_0,
    "net.hidden": _AT_LEAST_1,
    "net.enc_blocks": _AT_LEAST_0,
    "net.dec_blocks": _AT_LEAST_0,
    "net.dropout": _FRACTION,
    "net.viseme_context": _AT_LEAST_0,
    "net.viseme_map_hidden": _AT_LEAST_0,
    "net.leaky_slope": _AT_LEAST_0,
    "optim.lr": _POSITIVE,
    "optim.beta1": _FRACTION,
    "optim.beta2": _FRACTION,
    "optim.weight_decay": _AT_LEAST_0,
    "optim.grad_clip": _AT_LEAST_0,
    "optim.warmup_steps": _AT_LEAST_0,
    "optim.decay_start": (lambda v: 0 <= v <= 1, "a number in [0, 1]"),
    "loss.lambda_cls": _AT_LEAST_0,
    "loss.lambda_cyc": _AT_LEAST_0,
    "loss.lambda_gp": _AT_LEAST_0,
    "loss.lambda_mouth": _AT_LEAST_0,
    "loss.lambda_motion": _AT_LEAST_0,
    "loss.lambda_closure": _AT_LEAST_0,
    "loss.lambda_residual": _AT_LEAST_0,
    "loss.lambda_jitter": _AT_LEAST_0,
    "loss.closure_gap": _POSITIVE,
    "loss.lambda_id": _AT_LEAST_0,
    "loss.lambda_src": _AT_LEAST_0,
    "loss.viseme_smoothing": _FRACTION,
    "net.viseme_lookahead": _AT_LEAST_0,
    "gan.n_critic": _AT_LEAST_1,
    "gan.gp_every": _AT_LEAST_1,
    "gan.ema_decay": _FRACTION,
    "gan.critic_reverse": (lambda v: 0 <= v <= 1, "a number in [0, 1]"),
    "val.every": _AT_LEAST_0,
    "val.max_windows": _AT_LEAST_0,
    "val.batch_size": _AT_LEAST_1,
    "ckpt.every": _AT_LEAST_0,
    "ckpt.keep_last": _AT_LEAST_0,
    "log.every": _AT_LEAST_0,
}


#: Keys that were removed (options that did not help in what was measured) and the value each had
#: by default: a file holding that value still loads (it is what facts does now), another value
#: is a one-line ConfigError. Every ``config.toml`` of an older run directory names them all.
REMOVED_KEYS: dict[str, Any] = {
    "gru_kernel": "native",
    "net.viseme_other_gain": 1.0,
    "net.code_after_gru": False,
    "loss.cyc_warmup_steps": 0,
    "gan.g_lr_scale": 1.0,
    "gan.d_lr_scale": 1.0,
    "aug.style_shift": 0.0,
    "aug.gain": 0.0,
    "aug.moment_match": 0.0,
    "aug.smooth": 0,
}


def _skip_removed(key: str, value: Any, where: str) -> bool:
    """Whether ``key`` (or a table of removed keys, ``aug``) is removed and holds its old default, to
    be ignored; False for a key that never existed; a ConfigError for a removed key set otherwise."""
    if key in REMOVED_KEYS:
        default = REMOVED_KEYS[key]
        if isinstance(value, bool) is isinstance(default, bool) and value == default:
            return True
        raise ConfigError(f"{where}{key} was removed (it did not help in what was measured); "
                          f"delete it (only its old default, {_toml_value(default)}, is still accepted)")
    if not isinstance(value, dict) or not any(k.startswith(f"{key}.") for k in REMOVED_KEYS):
        return False
    for k, v in value.items():
        if not _skip_removed(f"{key}.{k}", v, where):
            raise ConfigError(f"{where}unknown key {f'{key}.{k}'!r}")
    return True


def _check_value(key: str, tp: Any, value: Any, where: str) -> Any:
    """``value`` converted to field type ``tp``, or a ConfigError naming ``key``."""
    def bad(expected: str) -> ConfigError:
        return ConfigError(f"{where}{key}: expected {expected}, got {value!r}")

    origin = typing.get_origin(tp)
    if tp is bool:
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if tp is int or tp is float:
        if isinstance(value, bool) or not isinstance(value, int if tp is int else (int, float)):
            raise bad("an integer" if tp is int else "a number")
        value = tp(value)
        ok, expected = _LIMITS.get(key, (math.isfinite, "a finite number"))
        if not (math.isfinite(value) and ok(value)):
            raise bad(expected)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise bad("a string")
        if key in _CHOICES and value not in _CHOICES[key]:
            raise bad("one of " + ", ".join(_CHOICES[key]))
        return value
    if origin is list:
        (item,) = typing.get_args(tp)
        if isinstance(value, str) and item is str:
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, list):
            raise bad("a list")
        return [_check_value(f"{key}[{i}]", item, v, where) for i, v in enumerate(value)]
    if origin is dict:
        _, item = typing.get_args(tp)
        if not isinstance(value, dict):
            raise bad("a table")
        return {str(k): _check_value(f"{key}.{k}", item, v, where) for k, v in value.items()}
    raise TypeError(f"unsupported config field type {tp!r}")  # a schema bug, not user input


def _apply(obj: Any, data: dict[str, Any], prefix: str, where: str, origins: dict[str, str]) -> None:
    """Set ``data``'s keys on ``obj``, recording in ``origins`` where each key was set."""
    hints = typing.get_type_hints(type(obj))
    names = {f.name for f in dataclasses.fields(obj)}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if k not in names:
            if _skip_removed(key, v, where):
                continue
            known = ", ".join(sorted(f"{prefix}{n}" for n in names))
            raise ConfigError(f"{where}unknown key {key!r} (known: {known})")
        tp = hints[k]
        if dataclasses.is_dataclass(tp):
            if not isinstance(v, dict):
                raise ConfigError(f"{where}{key}: expected a table of settings, got {v!r}")
            _apply(getattr(obj, k), v, f"{key}.", where, origins)
        else:
            setattr(obj, k, _check_value(key, tp, v, where))
            origins[key] = where


def parse_override(text: str) -> tuple[list[str], Any]:
    """``'optim.lr=3e-4'`` -> ``(['optim', 'lr'], 0.0003)``; non-TOML values stay strings."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"override {text!r}: expected key=value, e.g. optim.lr=3e-4")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.split("."), value


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> TrainConfig:
    """Defaults, then the TOML file at ``path``, then each ``key=value`` override, checked."""
    cfg = TrainConfig()
    origins: dict[str, str] = {}
    if path is not None:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"{p}: no such configuration file") from None
        except IsADirectoryError:
            raise ConfigError(f"{p}: is a directory, not a configuration file") from None
        except UnicodeDecodeError as e:
            raise ConfigError(f"{p}: not UTF-8 text ({e.reason} at byte {e.start})") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{p}: not valid TOML: {e}") from None
        _apply(cfg, data, "", f"{p}: ", origins)
    for text in overrides:
        parts, value = parse_override(text)
        nested: dict[str, Any] = {parts[-1]: value}
        for part in reversed(parts[:-1]):
            nested = {part: nested}
        _apply(cfg, nested, "", f"override {text!r}: ", origins)
    _check_network_size(cfg, origins)
    return cfg


_SIZE_KEYS = ("net.hidden", "net.enc_blocks", "net.dec_blocks", "net.viseme_map_hidden")


def _smallest_network(sizes: dict[str, int]) -> tuple[int, int]:
    """Parameters and residual blocks of the smallest network of these ``net.*`` sizes: one control,
    one style (the viseme map's width counts with its square, its middle layer)."""
    blocks = sizes["net.enc_blocks"] + sizes["net.dec_blocks"]
    return trunk_parameters(1, sizes["net.hidden"], blocks) + sizes["net.viseme_map_hidden"] ** 2, blocks


def _check_network_size(cfg: TrainConfig, origins: dict[str, str]) -> None:
    """Refuse network sizes whose smallest network would already hold more than
    :func:`facts.toolkit.limits.check_network_size` allows, naming the keys to blame (those whose
    default would make it fit, else every one that was set) and where each was set; the exact
    bound is checked again on each network's spec."""
    sizes = {key: getattr(cfg.net, key.removeprefix("net.")) for key in _SIZE_KEYS}
    parameters, blocks = _smallest_network(sizes)
    if parameters <= limits.MAX_NETWORK_PARAMETERS and blocks <= limits.MAX_NETWORK_BLOCKS:
        return
    defaults = NetConfig()

    def fits_without(key: str) -> bool:
        n, b = _smallest_network({**sizes, key: getattr(defaults, key.removeprefix("net."))})
        return n <= limits.MAX_NETWORK_PARAMETERS and b <= limits.MAX_NETWORK_BLOCKS

    named = [k for k in _SIZE_KEYS if k in origins and fits_without(k)] or [k for k in _SIZE_KEYS if k in origins]
    sources = {origins[k] for k in named}
    if len(sources) == 1:
        where, subject = sources.pop(), ", ".join(f"{k} = {sizes[k]}" for k in named)
    else:
        where, subject = "", ", ".join(f"{k} = {sizes[k]} ({origins[k].removesuffix(': ')})" for k in named)
    try:
        limits.check_network_size(parameters, blocks, subject, "networks of at least")
    except FactsError as e:
        raise ConfigError(f"{where}{e}") from None


def config_to_dict(cfg: TrainConfig) -> dict[str, Any]:
    """The configuration as nested plain data."""
    return dataclasses.asdict(cfg)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {v!r} as TOML")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else _toml_value(k)


def config_to_toml(cfg: TrainConfig) -> str:
    """TOML text that :func:`load_config` reads back to an equal configuration."""
    data = config_to_dict(cfg)
    top = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    sections = [
        f"\n[{k}]\n" + "\n".join(f"{_toml_key(kk)} = {_toml_value(vv)}" for kk, vv in v.items())
        for k, v in data.items()
        if isinstance(v, dict)
    ]
    return "# facts training configuration (merged)\n" + "\n".join(top) + "\n" + "\n".join(sections) + "\n"
