"""``facts train stargan``: the FACTS generator G and discriminator D (paper Section 2).

One training step is one D step (Wasserstein critic with gradient penalty, plus style
cross-entropy on real windows; with ``gan.gp_every = k`` the penalty only on every k-th step,
weighted by k); every ``gan.n_critic``-th step is followed by one G step
(adversarial term, D's classifier on the target style, L2 cycle consistency and the mouth
term: ``viseme`` through a frozen viseme classifier V from ``viseme_checkpoint``, NSPVD's
``cosine`` loss on the rig's mouth controls, or ``none``). Target styles are drawn per window
on the axes in ``gan.target_axes`` (all when empty), see
:func:`facts.train.losses.sample_target_styles`. Optional EMA of G (``gan.ema_decay``); the
EMA network is then the one validated and deployed. With ``gan.critic_reverse`` D reads some
windows reversed in time (:mod:`facts.train.critic_augment`).

Validation (deterministic: fixed targets, networks in eval mode) reports
``d_style_acc``/``style_acc`` (D's / the style classifier E's recognition of the target style
on the axes that changed; E from ``style_checkpoint``), ``viseme_agreement`` (frames where V
gives G(x, s') the same top viseme as x), ``cycle`` (L2 of G(G(x, s'), s) - x), ``jitter``
and ``jitter_ratio`` (generated over real mean squared acceleration), ``closures_kept`` (with
``loss.lambda_closure``: input frames with closed lips that stay closed) and
``score = style accuracy x viseme agreement``, which ``best.safetensors`` follows.

Training rows also carry D's style accuracy on real windows (``d_acc_real``) and on the
generated ones for the changed axes (``d_acc_fake``), and, with ``gan.diagnostics``, the
gradient norm of each weighted term of G's objective at G's output (``gn_*``).

Departures from the paper, each a config key whose default is the paper's value:
``net.style_to_output`` (the style code also reaches G's output layer),
``loss.lambda_id`` (identity term), ``gan.shift_init``,
``net.source_pool`` (one source-style estimate per take), ``net.affine_group`` (controls
G's trunk residual does not reach), ``net.affine_pivot`` (their gain about the rest pose),
``net.style_combos`` (the output's shift and gain per combination of labels), ``net.zero_out``
(G's output layer starts at zero), ``net.source_detach`` (only the source-style cross-entropy
trains G's recognition of the source style), ``gan.freeze_style_path`` (the output's shift and
gain stay at their initial moments), ``net.viseme_path`` (the shift of a control group depends
on the visemes a frozen copy of V reads in the input, :mod:`facts.train.viseme_path`; with
``net.viseme_causal`` it reads only past frames, so G streams).
With ``net.style_to_output`` G's source-style head learns the real windows' labels
(``loss.lambda_src``, logged as ``g_src``).

A classifier trained on a dataset with the same controls but other normalisation statistics
is used through an exact affine re-normalisation; V may also come from another dataset of the
same rig (:mod:`facts.train.foreign_classifier`: controls mapped by name, V's own
normalisation), which is how takes without audio get the viseme term. ``loss.lambda_motion``
adds the motion-keeping term of :mod:`facts.train.motion_loss`, ``loss.lambda_closure`` the
closure-keeping term of :mod:`facts.train.closure_loss`. Raises
:class:`~facts.toolkit.errors.FactsError` for a missing or mismatched classifier checkpoint,
unknown style axes, or a rig without a mouth group (``cosine``).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from torch import nn

from facts.datasets.styles import one_hot
from facts.statistics.closure import SPREAD, LipGapModel
from facts.statistics.fit import StyleStatistics
from facts.toolkit.errors import FactsError
from facts.toolkit.rigs import mouth_indices

from .checkpoint import build_model, check_controls, frozen_classifier, load_checkpoint
from .closure_loss import closure_loss, lip_gap
from .config import NetConfig
from .critic_augment import reversal_mask, reverse_where
from .ema import EMA
from .foreign_classifier import load_foreign_viseme, reader_input_map, viseme_source_line
from .gru import resolve_gp_mode
from .losses import (
    discriminator_loss,
    generator_terms,
    gradient_norms_at,
    gradient_penalty,
    loss_weights,
    mouth_loss,
    sample_target_styles,
    source_style_loss,
    style_accuracy,
)
from .motion_loss import jitter_hinge, motion_columns, motion_loss
from .networks import Discriminator, Generator, GeneratorOptions, VisemeReader, split_axes
from .seeding import VALIDATION_STREAM
from .statistics_path import jitter_band
from .train_viseme import viseme_weight_vector
from .trainer import Trainer, frozen, net_spec
from .validation import Tally, agreement_stats, jitter
from .viseme_path import fit_viseme_path


class Renormalised(nn.Module):
    """Feeds a network trained under other normalisation statistics: ``net(x * a + b, ...)``."""

    def __init__(self, net: nn.Module, scale: torch.Tensor, shift: torch.Tensor) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("scale", scale)
        self.register_buffer("shift", shift)

    def forward(self, x: torch.Tensor, *args: Any) -> Any:
        return self.net(x * self.scale + self.shift, *args)


def load_classifier(path: str, kind: str, store: Any, device: torch.device, what: str) -> nn.Module:
    """A frozen classifier of ``kind`` from ``path``, in eval mode, fitted to ``store``'s data.

    Its controls must be the dataset's; other normalisation statistics are bridged exactly
    (:class:`Renormalised`).
    """
    ckpt = load_checkpoint(path)
    if ckpt.kind != kind:
        raise FactsError(f"{path}: {what} must be a {kind} checkpoint, this one is a {ckpt.kind}")
    check_controls(ckpt, tuple(store.control_names), f"dataset {store.path}")
    dataset_axes = [(n, tuple(labels)) for n, labels in store.style_axes]
    if kind == "style" and [tuple(a) for a in ckpt.data.style_axes] != dataset_axes:
        raise FactsError(f"{path}: style axes {ckpt.data.style_axes} differ from the dataset's {store.style_axes}")
    net: nn.Module = build_model(ckpt)
    mean_d, std_d = torch.as_tensor(store.mean), torch.as_tensor(store.std)
    mean_c, std_c = torch.as_tensor(ckpt.data.mean), torch.as_tensor(ckpt.data.std)
    if not (torch.equal(mean_d, mean_c) and torch.equal(std_d, std_c)):
        # x_raw = x * std_d + mean_d; the classifier wants (x_raw - mean_c) / std_c.
        net = Renormalised(net, std_d / std_c, (mean_d - mean_c) / std_c)
    return frozen_classifier(net, device)


def _mouth_columns(store: Any) -> list[int]:
    """The store's mouth-control columns, for the cosine mouth term."""
    try:
        return mouth_indices(store.rig, store.control_names)
    except FactsError as e:
        raise FactsError(f"loss.mouth=cosine: {e}") from None


class StarGANTrainer(Trainer):
    """Trains G and D with the FACTS objective.

    ``lip_gap`` (the face mesh's linear lip gap, :class:`LipGapModel`) is needed by
    ``loss.lambda_closure``; ``facts train stargan`` computes it from the mesh.
    """

    kind = "stargan"
    default_best = ("score", "max")

    def __init__(self, cfg: Any, store: Any, run_dir: Any, env: Any = None,
                 lip_gap: LipGapModel | None = None) -> None:
        self.lip_gap = lip_gap
        super().__init__(cfg, store, run_dir, env)

    def build(self) -> None:
        g = self._build_generator()
        self._start_style_path(g)
        self.nets["discriminator"] = Discriminator(net_spec("discriminator", self.cfg, self.store)).to(self.device)
        self.opts["generator"] = self.make_adam(self.nets["generator"])
        self.opts["discriminator"] = self.make_adam(self.nets["discriminator"])
        self.target_gen = self.make_generator("targets", 1)
        self.gp_gen = self.make_generator("penalty", 2)
        self.reverse_gen = self.make_generator("reverse", 3) if self.cfg.gan.critic_reverse > 0 else None
        self.gp_mode = resolve_gp_mode(self.cfg.gan.gp_gru, self.device)
        self.weights = loss_weights(self.cfg.loss)
        self.change = self._changed_axes()
        self.ema = EMA(self.nets["generator"], self.cfg.gan.ema_decay) if self.cfg.gan.ema_decay > 0 else None
        self._load_classifiers()
        self._prepare_terms()
        self._g_metrics: dict[str, torch.Tensor] = {}
        self._last_gp = torch.zeros((), device=self.device)

    def _build_generator(self) -> Generator:
        """G from ``net.*`` (:meth:`_generator_options`), with a viseme path's V copied in."""
        options, reader = self._generator_options()
        spec = dataclasses.replace(net_spec("generator", self.cfg, self.store), generator=options)
        g = self.nets["generator"] = Generator(spec).to(self.device)
        if reader is not None:
            g.reader.load_state_dict(reader.state_dict())
        return g

    def _generator_options(self) -> tuple[GeneratorOptions, nn.Module | None]:
        """``net.*`` resolved on the dataset as G's options (the style options only with
        ``net.style_to_output``), and with ``net.viseme_path`` the V it reads with."""
        net = self.cfg.net
        if net.base:
            return self._base_options(), None
        for key, on in (("net.still_only", net.still_only), ("net.still_only_group", net.still_only_group),
                        ("net.mouth_still_below", net.mouth_still_below > 0),
                        ("net.mouth_gain_floor", net.mouth_gain_floor > 0),
                        ("net.keep_jitter", net.keep_jitter),
                        ("net.jitter_scope", net.jitter_scope != NetConfig.jitter_scope),
                        ("net.speech_from_take", net.speech_from_take),
                        ("net.keep_closures", net.keep_closures),
                        ("net.closure_quantile", net.closure_quantile > 0),
                        ("net.closure_group", net.closure_group),
                        ("net.residual_seconds", net.residual_seconds != NetConfig.residual_seconds),
                        ("loss.lambda_residual", self.cfg.loss.lambda_residual > 0)):
            if on:
                raise FactsError(f"{key} belongs to a generator on a statistical base: set net.base=moments")
        style: dict[str, Any] = {}
        if net.style_to_output:
            style = {"style_to_output": True, "style_scale": net.style_scale, "style_combos": net.style_combos,
                     "source_detach": net.source_detach, "source_pool": net.source_pool}
        affine = self._affine_options()
        if net.viseme_causal and not net.viseme_path:
            raise FactsError("net.viseme_causal makes the viseme path causal: it needs net.viseme_path (e.g. mouth)")
        path, reader = self._viseme_path_options() if net.viseme_path else ({}, None)
        return GeneratorOptions(**style, zero_out=net.zero_out, **affine, **path), reader

    def _base_options(self) -> GeneratorOptions:
        """``net.base`` and the keys that go with it, resolved on the dataset's rig and frame rate."""
        net = self.cfg.net
        clash = [k for k, on in (("net.style_to_output", net.style_to_output), ("net.viseme_path", net.viseme_path),
                                 ("net.affine_group", net.affine_group)) if on]
        if clash:
            raise FactsError(f"net.base={net.base} starts G from the statistics' transfer, which replaces the style "
                             f"path: turn off {', '.join(clash)}")
        if net.closure_quantile > 0 and not net.keep_closures:
            raise FactsError("net.closure_quantile sets how net.keep_closures keeps closed lips: set "
                             "net.keep_closures=true")
        if net.closure_group and not net.keep_closures:
            raise FactsError("net.closure_group narrows which controls net.keep_closures blends back: set "
                             "net.keep_closures=true")
        if net.keep_closures and self.lip_gap is None:
            raise FactsError("net.keep_closures needs the face mesh's lip gap (facts train stargan computes it from "
                             "the bundled ARKit face, or from --mesh)")
        fps = float(self.store.fps)
        window = max(1, 2 * round(net.residual_seconds * fps / 2) + 1)  # centred, so odd
        if net.jitter_scope != NetConfig.jitter_scope and not net.keep_jitter:
            raise FactsError(f"net.jitter_scope={net.jitter_scope!r} says how net.keep_jitter keeps the input's "
                             "jitter: set net.keep_jitter=true")
        group: tuple[int, ...] = ()
        if net.still_only_group:
            if not net.still_only:
                raise FactsError("net.still_only_group narrows net.still_only to a group: set net.still_only=true")
            group = tuple(motion_columns(self.store.rig, self.store.control_names, net.still_only_group,
                                         "net.still_only_group"))
        mouth: tuple[int, ...] = ()
        if net.mouth_still_below > 0:
            if not net.still_only:
                raise FactsError("net.mouth_still_below sets where the mouth counts as still: set net.still_only=true")
            try:
                mouth = tuple(mouth_indices(self.store.rig, self.store.control_names))
            except FactsError:
                mouth = ()  # a rig without mouth controls: nothing for the key to hold
        closing: tuple[int, ...] = ()
        if net.closure_group:
            closing = tuple(motion_columns(self.store.rig, self.store.control_names, net.closure_group,
                                           "net.closure_group"))
            if self.lip_gap is not None:
                coef = self.lip_gap.for_controls(tuple(self.store.control_names))
                if not np.any(coef[list(closing)] != 0):
                    raise FactsError(f"net.closure_group={net.closure_group!r}: none of its controls moves the "
                                     f"lips' gap on {self.lip_gap.source}, so none could close the lips")
        speech = self._speech_columns() if net.speech_from_take or net.mouth_gain_floor > 0 else ()
        floored = speech if net.mouth_gain_floor > 0 else ()
        return GeneratorOptions(base=net.base, residual_window=window,
                                mouth_gain_floor=net.mouth_gain_floor if floored else 0.0,
                                gain_floor_columns=floored,
                                still_only=net.still_only, still_below=net.still_below, still_group=group,
                                mouth_still_below=net.mouth_still_below if mouth else 0.0, mouth_columns=mouth,
                                keep_jitter=jitter_band(fps) if net.keep_jitter else 0,
                                jitter_weights=(tuple(float(v) for v in self.store.std)
                                                if net.keep_jitter and net.jitter_scope == "take" else ()),
                                speech_columns=speech if net.speech_from_take else (),
                                keep_closures=SPREAD * fps / 60.0 if net.keep_closures else 0.0,
                                closure_quantile=net.closure_quantile, closure_columns=closing)

    def _speech_columns(self) -> tuple[int, ...]:
        """The rig's ``speech`` controls' columns (``net.speech_from_take``, ``net.mouth_gain_floor``);
        none for a rig without speech controls, which those keys then leave alone."""
        try:
            return tuple(motion_columns(self.store.rig, self.store.control_names, "speech"))
        except FactsError:
            return ()

    def _affine_options(self) -> dict[str, Any]:
        """``net.affine_group`` as its columns and, with ``net.affine_pivot = rest``, their rest pose."""
        net = self.cfg.net
        if net.affine_pivot == "rest" and not net.affine_group:
            raise FactsError("net.affine_pivot=rest applies to net.affine_group's controls: name a group (e.g. jaw)")
        if not net.affine_group:
            return {}
        columns = motion_columns(self.store.rig, self.store.control_names, net.affine_group, "net.affine_group")
        if net.affine_pivot != "rest":
            return {"affine_group": tuple(columns)}
        if not (net.style_to_output and net.style_scale):
            raise FactsError("net.affine_pivot=rest scales about the rest pose with the per-label gain: "
                             "it needs net.style_to_output and net.style_scale")
        mean, std = self.store.mean, self.store.std
        # raw 0, normalised
        return {"affine_group": tuple(columns), "affine_pivot": tuple(float(-mean[c] / std[c]) for c in columns)}

    def _viseme_path_options(self) -> tuple[dict[str, Any], nn.Module]:
        """``net.viseme_path`` and its ``net.viseme_*`` keys as G's options (a frozen copy of the
        loss's V, :class:`VisemeReader`), and that V."""
        cfg = self.cfg
        if not (cfg.net.style_to_output and cfg.net.style_scale and cfg.net.style_combos):
            raise FactsError("net.viseme_path conditions the per-combination style path: it needs "
                             "net.style_to_output, net.style_scale and net.style_combos")
        if not cfg.viseme_checkpoint:
            raise FactsError("net.viseme_path reads the input's visemes with V: give viseme_checkpoint=PATH")
        ckpt = load_checkpoint(cfg.viseme_checkpoint)
        if ckpt.kind != "viseme":
            raise FactsError(f"{cfg.viseme_checkpoint}: viseme_checkpoint must be a viseme checkpoint, "
                             f"this one is a {ckpt.kind}")
        spec = ckpt.specs[ckpt.default_part()]
        if cfg.net.viseme_causal and spec.viseme_lookahead:
            raise FactsError(f"{cfg.viseme_checkpoint}: net.viseme_causal needs a causal V, and this one reads "
                             f"{spec.viseme_lookahead} frames ahead; train one with net.viseme_lookahead=0")
        index, scale, shift = reader_input_map(ckpt, self.store)
        columns = motion_columns(self.store.rig, self.store.control_names, cfg.net.viseme_path, "net.viseme_path")
        reader = VisemeReader(spec=spec, index=tuple(index), scale=tuple(scale), shift=tuple(shift),
                              columns=tuple(columns))
        options = {"viseme_path": reader, "viseme_context": cfg.net.viseme_context,
                   "viseme_causal": cfg.net.viseme_causal, "viseme_map_hidden": cfg.net.viseme_map_hidden}
        return options, build_model(ckpt)

    def _start_base(self, g: Generator) -> None:
        """With ``net.base``: its moments per label combination (the training split's, normalised),
        the training range, the raw scale the stillness test reads and the lip gap in normalised units."""
        if g.base is None:
            return
        store = self.store
        mean, std = np.asarray(store.mean, np.float64), np.asarray(store.std, np.float64)
        stats = StyleStatistics.from_store(store)
        means, sds = [], []
        for key in itertools.product(*(range(len(labels)) for _, labels in store.style_axes)):
            m = _seen_moments(stats, key)
            means.append((m.mean - mean) / std)
            sds.append(m.sd / std)
        with torch.no_grad():
            g.base.mean.copy_(torch.as_tensor(np.stack(means), dtype=torch.float32))
            g.base.sd.copy_(torch.as_tensor(np.stack(sds), dtype=torch.float32))
            g.base.low.copy_(torch.as_tensor((np.asarray(store.min, np.float64) - mean) / std, dtype=torch.float32))
            g.base.high.copy_(torch.as_tensor((np.asarray(store.max, np.float64) - mean) / std, dtype=torch.float32))
            if g.raw_std is not None:
                g.raw_std.copy_(torch.as_tensor(std, dtype=torch.float32))
            if g.closures is not None:
                coef = self.lip_gap.for_controls(tuple(store.control_names))
                g.closures.coef.copy_(torch.as_tensor(coef * std, dtype=torch.float32))
                g.closures.offset.fill_(float(self.lip_gap.offset + mean @ coef))

    def _g_code(self, source: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """G's style input for windows of style ``source`` sent to ``target``: the target's code, or
        with ``net.base`` the source's and the target's side by side."""
        if self.nets["generator"].needs_source:
            return torch.cat([self._code(source), self._code(target)], dim=-1)
        return self._code(target)

    def _start_style_path(self, g: Generator) -> None:
        """With ``gan.shift_init = data``: G's shift and gain (and viseme map) fitted to the training
        split; with ``gan.freeze_style_path``: kept there."""
        cfg = self.cfg
        self._start_base(g)
        if not cfg.net.style_to_output:
            return
        if cfg.gan.shift_init == "data":
            shifts, log_gains = (combination_statistics if cfg.net.style_combos else label_statistics)(self.store)
            if g.reader is not None:
                n_train = len(self.store.takes.in_split("train"))
                kind = (f"a linear map and an MLP correction (width {cfg.net.viseme_map_hidden})"
                        if cfg.net.viseme_map_hidden else "a linear map")
                self._say(f"net.viseme_path: fitting {kind} of V's visemes to {len(g.viseme_columns.nonzero())} "
                          f"controls on {n_train} training takes")
                intercepts, sds, present = fit_viseme_path(self.store, g, seed=cfg.seed, say=self._say)
                shifts[present], log_gains[present] = intercepts[present], sds[present]
            with torch.no_grad():
                g.style_shift.weight.copy_(shifts.T.to(self.device))
                if cfg.net.style_scale:
                    g.style_log_gain.weight.copy_(log_gains.T.to(self.device))
        if cfg.gan.freeze_style_path:
            layers = (g.style_shift, *([g.style_log_gain] if cfg.net.style_scale else []),
                      *([g.viseme_map] if g.reader is not None else []))
            for layer in layers:
                for p in layer.parameters():
                    p.requires_grad_(False)

    def _changed_axes(self) -> list[int]:
        """The style axes targets change (``gan.target_axes``; all when empty)."""
        axes, names = self.cfg.gan.target_axes, [n for n, _ in self.axes]
        unknown = [a for a in axes if a not in names]
        if unknown:
            raise FactsError(f"gan.target_axes: unknown style axis {unknown[0]!r}; axes: {', '.join(names)}")
        return [names.index(a) for a in axes] if axes else list(range(len(names)))

    def _load_classifiers(self) -> None:
        """The frozen V of the viseme term and validation, and E for validation (when given)."""
        cfg, lc = self.cfg, self.cfg.loss
        no_visemes = not self.store.takes.has_visemes.any()
        if lc.mouth == "viseme" and not cfg.viseme_checkpoint:
            raise FactsError("loss.mouth=viseme needs viseme_checkpoint=PATH (train one with facts train viseme"
                             + (" on a dataset of the same rig with audio, e.g. facts synth" if no_visemes else "")
                             + "), or choose loss.mouth=cosine or none")
        self.viseme = (load_foreign_viseme(cfg.viseme_checkpoint, self.store, self.device)
                       if cfg.viseme_checkpoint else None)
        if self.viseme is not None and no_visemes:
            self._say(viseme_source_line(cfg.viseme_checkpoint, self.store))
        self.style = (load_classifier(cfg.style_checkpoint, "style", self.store, self.device, "style_checkpoint")
                      if cfg.style_checkpoint else None)
        self.viseme_weights = viseme_weight_vector(lc.viseme_weights, self.device)

    def _prepare_terms(self) -> None:
        """What the mouth, motion and closure terms read: columns, statistics, the lip gap."""
        lc = self.cfg.loss
        self.mouth = _mouth_columns(self.store) if lc.mouth == "cosine" else []
        self.motion = (motion_columns(self.store.rig, self.store.control_names, lc.motion_group)
                       if lc.lambda_motion > 0 else [])
        self.mean = torch.as_tensor(self.store.mean, device=self.device)
        self.std = torch.as_tensor(self.store.std, device=self.device)
        # The training range in normalised units: what an export clamps G's output to.
        self.low = (torch.as_tensor(self.store.min, device=self.device) - self.mean) / self.std
        self.high = (torch.as_tensor(self.store.max, device=self.device) - self.mean) / self.std
        self.closure_coef = None
        if lc.lambda_closure > 0:
            if self.lip_gap is None:
                raise FactsError("loss.lambda_closure needs the face mesh's lip gap (facts train stargan computes it "
                                 "from the bundled ARKit face, or from --mesh)")
            self.closure_coef = torch.as_tensor(self.lip_gap.for_controls(tuple(self.store.control_names)),
                                                dtype=torch.float32, device=self.device)

    def checkpoint_parts(self) -> dict[str, nn.Module]:
        parts = dict(self.nets)
        if self.ema is not None:
            parts["generator_ema"] = self.ema.model
        return parts

    def _code(self, styles: torch.Tensor) -> torch.Tensor:
        return one_hot(styles, self.axes)

    def penalty_critic(self, z: torch.Tensor) -> torch.Tensor:
        """D's critic score of ``z`` for the penalty: twice differentiable (``gan.gp_gru``), in
        fp32 or, with ``gan.gp_precision=amp``, under the step's autocast."""
        amp = self.cfg.gan.gp_precision == "amp"
        with self.autocast() if amp else torch.autocast(device_type=self.device.type, enabled=False):
            return self.nets["discriminator"](z.float(), self.gp_mode)[0].float()

    def _more_generator_terms(self, x: torch.Tensor, x_fake: torch.Tensor, src_logits: torch.Tensor | None,
                              styles: torch.Tensor, code: torch.Tensor) -> Iterator[tuple[str, torch.Tensor]]:
        """G's terms beyond the paper's that are on, unweighted, each computed as the iteration
        reaches it: the source style (``net.style_to_output``), motion, closure, residual (``net.base``)
        and jitter terms."""
        if src_logits is not None:
            yield "src", source_style_loss(src_logits, styles, self.axis_sizes)
        if self.motion:
            yield "motion", motion_loss(x, x_fake, self.motion, self.low, self.high)
        if self.weights.residual > 0:
            with torch.no_grad():
                start = self.nets["generator"].start(x, code)
            yield "residual", (x_fake.float() - start.float()).abs().mean()
        if self.weights.jitter > 0:
            yield "jitter", jitter_hinge(x, x_fake)
        if self.closure_coef is not None:
            yield "closure", closure_loss(x, x_fake, self.mean, self.std, self.lip_gap.offset, self.closure_coef,
                                          self.cfg.loss.closure_gap)

    def _critic_view(self, *windows: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``windows`` as D reads them: with ``gan.critic_reverse``, one draw of which windows are
        reversed in time, applied alike to each of ``windows`` (a real batch and its generated one)."""
        if self.reverse_gen is None:
            return windows
        mask = reversal_mask(windows[0].shape[0], self.cfg.gan.critic_reverse, self.reverse_gen, windows[0].device)
        return tuple(reverse_where(w, mask) for w in windows)

    def train_step(self, step: int) -> dict[str, torch.Tensor]:
        weights = self.weights
        batch = self.sampler.sample()
        x, s = batch.controls, batch.styles
        s_trg = sample_target_styles(s, self.axis_sizes, self.change, self.cfg.gan.target_mode, self.target_gen)
        c_trg, c_back, c_same = self._g_code(s, s_trg), self._g_code(s_trg, s), self._g_code(s, s)
        G, D = self.fwd["generator"], self.fwd["discriminator"]

        # Critic step: real and fake windows in one forward pass.
        with self.autocast():
            with torch.no_grad():
                x_fake, _ = G(x, c_trg)
            x_seen, fake_seen = self._critic_view(x, x_fake)
            critic, logits = D(torch.cat([x_seen, fake_seen]))
        b = x.shape[0]
        lazy = self.cfg.gan.gp_every
        if step % lazy == 0:
            penalty = gradient_penalty(self.penalty_critic, x_seen, fake_seen, self.gp_gen)
            self._last_gp = penalty.detach()
        else:
            penalty = critic.new_zeros(())
        d_weights = dataclasses.replace(weights, gp=weights.gp * lazy)
        loss_d, metrics = discriminator_loss((critic[:b], logits[:b]), critic[b:], s, self.axis_sizes,
                                             penalty, d_weights)
        metrics["d_gp"] = self._last_gp
        self.backward_and_step(loss_d, "discriminator")
        metrics["d_acc_real"] = style_accuracy(logits[:b].detach(), s, self.axis_sizes).mean()
        hits, count = _changed_hits(logits[b:].detach(), s_trg, s_trg != s, self.axis_sizes)
        metrics["d_acc_fake"] = hits.float() / count.clamp_min(1)

        if (step + 1) % self.cfg.gan.n_critic == 0:
            with frozen(self.nets["discriminator"]), self.autocast():
                x_fake, _, src_logits = self.nets["generator"].forward_with_source(x, c_trg)
                d_fake = D(self._critic_view(x_fake)[0])
                x_cycle, _ = G(x_fake, c_back)
                mouth = mouth_loss(self.cfg.loss.mouth, x, x_fake, viseme_net=self.viseme,
                                   viseme_weights=self.viseme_weights, mouth=self.mouth, mean=self.mean, std=self.std)
                x_same = G(x, c_same)[0] if weights.ident > 0 else None
                more = self._more_generator_terms(x, x_fake, src_logits, s, c_trg)
                terms, g_metrics = generator_terms(d_fake, s_trg, self.axis_sizes, x, x_cycle, mouth, weights, x_same,
                                                   more)
                loss_g = sum(terms.values())
            if self.cfg.gan.diagnostics:
                same = {"id": terms.pop("id")} if "id" in terms else {}
                # The source-style term trains G's recognition head, not its output: no norm there.
                norms = gradient_norms_at({k: v for k, v in terms.items() if k != "src"}, x_fake)
                if same:
                    norms.update(gradient_norms_at(same, x_same))
                g_metrics.update({f"gn_{k}": v for k, v in norms.items()})
            self.backward_and_step(loss_g, "generator")
            if self.ema is not None:
                self.ema.update(self.nets["generator"])
            self._g_metrics = g_metrics
        return {**metrics, **self._g_metrics}

    def deployed_generator(self) -> nn.Module:
        """The generator validation measures and users deploy (the EMA one when enabled)."""
        return self.ema.model if self.ema is not None else self.nets["generator"]

    def validate(self) -> dict[str, float]:
        G = self.deployed_generator().eval()
        D = self.nets["discriminator"].eval()
        gen = torch.Generator(device=self.device)
        gen.manual_seed(self.cfg.seed + VALIDATION_STREAM)
        tally = Tally()
        for batch in self.val_batches():
            x, s = batch.controls, batch.styles
            b = x.shape[0]
            s_trg = sample_target_styles(s, self.axis_sizes, self.change, self.cfg.gan.target_mode, gen)
            changed = s_trg != s
            x_fake, _ = G(x, self._g_code(s, s_trg))
            x_cycle, _ = G(x_fake, self._g_code(s_trg, s))
            critic_real, _ = D(x)
            critic_fake, d_logits = D(x_fake)
            tally.add_mean("wasserstein", critic_real.float().mean() - critic_fake.float().mean(), b)
            tally.add("d_style_acc", *_changed_hits(d_logits, s_trg, changed, self.axis_sizes))
            if self.style is not None:
                tally.add("style_acc", *_changed_hits(self.style(x_fake), s_trg, changed, self.axis_sizes))
            if self.viseme is not None:
                real_v, _ = self.viseme(x)
                fake_v, _ = self.viseme(x_fake)
                tally.add("viseme_agreement", *agreement_stats(fake_v, real_v))
            if self.closure_coef is not None:
                closed = self.cfg.loss.closure_gap
                shut = lip_gap(x, self.mean, self.std, self.lip_gap.offset, self.closure_coef) < closed
                kept = lip_gap(x_fake, self.mean, self.std, self.lip_gap.offset, self.closure_coef) < closed
                tally.add("closures_kept", (shut & kept).sum(), shut.sum())
            tally.add_mean("cycle", torch.mean((x_cycle.float() - x.float()) ** 2), b)
            tally.add_mean("jitter", jitter(x_fake), b)
            tally.add_mean("jitter_real", jitter(x), b)
        out = tally.means()
        if not out:
            return out
        out["jitter_ratio"] = out["jitter"] / max(out.pop("jitter_real"), 1e-12)
        style_acc = out.get("style_acc", out.get("d_style_acc", 0.0))
        out["score"] = style_acc * out.get("viseme_agreement", 1.0)
        return out

    def extra_state(self) -> dict[str, Any]:
        return {"g_metrics": {k: v.detach().cpu() for k, v in self._g_metrics.items()}}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self._g_metrics = {k: v.to(self.device) for k, v in state.get("g_metrics", {}).items()}


def _seen_moments(stats: StyleStatistics, key: tuple[int, ...]) -> Any:
    """The moments of label combination ``key``, or, for one the training split lacks, of the
    frames sharing as many of its labels (first axes first) as were seen."""
    for n in range(len(key), 0, -1):
        style = dict(enumerate(key[:n]))
        if stats.seen(style):
            return stats.moments(style)
    return stats.moments({})


def label_statistics(store: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """``(shifts [C, N], log_gains [C, N])``: per style label, the training split's mean
    normalised controls of its frames and the log of their standard deviations, each minus
    its mean over the axis's labels (the start of G's per-label shift and gain)."""
    takes = store.takes
    n = len(store.control_names)
    mean, std = np.asarray(store.mean, np.float64), np.asarray(store.std, np.float64)
    shifts, gains = [], []
    for a, (_, labels) in enumerate(store.style_axes):
        mu, log_sd = [], []
        for j in range(len(labels)):
            s1, s2, count = np.zeros(n), np.zeros(n), 0
            for r in takes.in_split("train"):
                if int(takes.styles[r][a]) == j:
                    lo, length = int(takes.offset[r]), int(takes.length[r])
                    z = (np.asarray(store.frames[lo : lo + length], np.float64) - mean) / std
                    s1, s2, count = s1 + z.sum(0), s2 + (z * z).sum(0), count + length
            m = s1 / max(count, 1)
            mu.append(m)
            log_sd.append(0.5 * np.log(np.maximum(s2 / max(count, 1) - m * m, 1e-6)))
        mu_a, sd_a = np.stack(mu), np.stack(log_sd)
        shifts.append(mu_a - mu_a.mean(0, keepdims=True))
        # Within [-0.5, 0.5] so that a source-target difference stays inside G's clamp of +-1.
        gains.append(np.clip(sd_a - sd_a.mean(0, keepdims=True), -0.5, 0.5))
    return (torch.as_tensor(np.concatenate(shifts), dtype=torch.float32),
            torch.as_tensor(np.concatenate(gains), dtype=torch.float32))


def combination_statistics(store: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """``(means [K, N], log_sds [K, N])`` per combination of style labels (K of them, in the
    order of :func:`~facts.train.networks.combination_code`): the training split's mean
    normalised controls of its frames and the log of their standard deviations. A combination
    without training frames gets the sum over the axes of :func:`label_statistics`."""
    takes = store.takes
    n = len(store.control_names)
    mean, std = np.asarray(store.mean, np.float64), np.asarray(store.std, np.float64)
    sizes = [len(labels) for _, labels in store.style_axes]
    acc: dict[tuple[int, ...], list] = {}
    for r in takes.in_split("train"):
        key = tuple(int(v) for v in takes.styles[r])
        lo, length = int(takes.offset[r]), int(takes.length[r])
        z = (np.asarray(store.frames[lo : lo + length], np.float64) - mean) / std
        a = acc.setdefault(key, [np.zeros(n), np.zeros(n), 0])
        a[0], a[1], a[2] = a[0] + z.sum(0), a[1] + (z * z).sum(0), a[2] + length
    shifts, gains = (t.numpy().astype(np.float64) for t in label_statistics(store))
    offsets = np.cumsum([0, *sizes[:-1]])
    means, log_sds = [], []
    for key in itertools.product(*(range(s) for s in sizes)):
        if key in acc and acc[key][2] > 0:
            s1, s2, count = acc[key]
            m = s1 / count
            means.append(m)
            log_sds.append(0.5 * np.log(np.maximum(s2 / count - m * m, 1e-6)))
        else:
            rows = [int(o) + k for o, k in zip(offsets, key)]
            means.append(shifts[rows].sum(0))
            log_sds.append(gains[rows].sum(0))
    return (torch.as_tensor(np.stack(means), dtype=torch.float32),
            torch.as_tensor(np.stack(log_sds), dtype=torch.float32))


def _changed_hits(
    logits: torch.Tensor, target: torch.Tensor, changed: torch.Tensor, axis_sizes: tuple[int, ...]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Correct predictions of the target label on the (window, axis) pairs that changed."""
    pred = torch.stack([p.argmax(-1) for p in split_axes(logits, axis_sizes)], dim=1)
    return ((pred == target) & changed).sum(), changed.sum()

