"""The paper's four networks (Section 2.1): generator G, discriminator D, viseme classifier V
and the measuring style classifier E.

All share one shape: a per-frame encoder (linear to ``hidden``, then residual MLP blocks), a
single-layer GRU over time (:class:`facts.train.gru.GRU`), and a per-frame decoder (residual
blocks) followed by linear heads. Dropout (``dropout``, 0.4 in the paper) follows every
layer except the GRU and the output heads. They run on any sequence length.

- :class:`Generator` ``G(x, s', h0=None) -> (y, h_n)``: the style code ``s' [B, C]`` is
  repeated over time and concatenated to ``x``; ``y = x + decoder(...)`` (the skip connection).
  With ``extra["style_to_output"]`` (a departure from the paper, off by default) the style also
  reaches the output layer: a per-frame head recognises the source style from the trunk's
  features (``q``, per-axis softmax) and the output adds ``B (s' - q)``, a learned shift per
  style label (``B``: one vector of controls per label). Sending a take to its own style adds
  nothing and the cycle's two shifts cancel, so a per-style offset is easy from the first step;
  the trunk's change ``decoder(...)`` then carries what an offset cannot. With
  ``extra["style_scale"]`` as well, each label also has a log-gain vector ``A``:
  ``y = B s' + exp(A (s' - q)) * (x - B q) + decoder(...)`` (the exponent clamped to
  [-1, 1]), per-control moment matching
  between the recognised source style and the target as the starting point. With
  ``extra["style_combos"]`` too, ``B`` and ``A`` have one vector per *combination* of labels
  (:func:`combination_code`, the outer product of the axes' codes) instead of one per label,
  so an actor's sadness can differ from another's: started from each combination's moments
  this is exactly per-control moment matching between the styles' training moments.
  With ``extra["zero_out"]`` the trunk's output layer starts at zero, so G starts as its skip
  connection (and style path) alone instead of adding the random trunk's change.
  With ``extra["source_detach"]`` the output path uses ``q`` without its gradient: only the
  source-style cross-entropy trains the recognition, so G's other terms cannot use ``q`` as a
  second style knob (the forward pass is unchanged).
  With ``extra["source_pool"] = "sequence"`` the source logits are averaged over the whole input
  before the softmax, so one source estimate (one shift and gain) holds for a whole take:
  the map from input to output is then affine per control and keeps the speech's motion
  exactly; such a G sees the whole take at once (no streaming chunks). ``extra["affine_columns"]``
  lists controls the trunk's residual ``decoder(...)`` does not reach: they keep only the
  skip connection (and the per-label shift and gain), so their motion passes through. With
  ``extra["affine_rest"]`` (their rest pose, normalised; needs ``style_scale``) those controls
  are only scaled, about the rest pose: ``y = r + exp(A (s' - q)) * (x - r)``.
  With ``extra["viseme_path"]`` (needs ``style_combos``; :mod:`facts.train.viseme_path`) the
  shift also depends on the visemes a frozen copy of V reads in the input: per combination, a
  linear map of V's probabilities around each frame to a group of controls (the mouth; with
  ``viseme_path["hidden"]`` a shared MLP with a head per combination), so the path starts as
  viseme-conditioned moment matching; such a G reads frames ahead (no streaming), unless
  ``viseme_path["causal"]`` (a causal V; smoothing and context end at each frame): it then
  streams with a state of :attr:`Generator.state_size` numbers per take, its GRU state, V's
  and the last probabilities the features read.
- :class:`Discriminator` ``D(x) -> (critic [B], style_logits [B, C])``: no style input, no
  skip; both heads read the decoder features averaged over time (mean pooling), so one score
  and one set of per-axis logits per window.
- :class:`VisemeClassifier` ``V(x, h0=None) -> (logits [B, T, 16], h_n)``: per-frame logits.
- :class:`StyleClassifier` ``E(x) -> style_logits [B, C]``: D's shape without the critic,
  trained only on real data to measure transfer.

Style logits concatenate the axes in dataset order; :func:`split_axes` cuts them per axis.
:class:`NetSpec` holds every hyperparameter needed to rebuild a network
(:func:`build_network`); checkpoints store it. Raises :class:`ValueError` on a bad spec.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from torch import nn

from facts.phonemes.visemes import N_VISEMES

from .gru import GRU
from .layers import Dropout, LeakyReLU
from .viseme_path import VisemeMap, causal_features_from, context_features, history_frames, smooth_probs

NETWORK_KINDS: tuple[str, ...] = ("generator", "discriminator", "viseme", "style")
#: How G's source-style head pools over time: per ``frame`` (causal, streams) or over the ``sequence``.
SOURCE_POOLS: tuple[str, ...] = ("frame", "sequence")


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
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n_styles(self) -> int:
        """C, the length of the concatenated style code."""
        return int(sum(self.axis_sizes))

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (:meth:`from_json` reverses it)."""
        d = asdict(self)
        d["axis_sizes"] = list(self.axis_sizes)
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "NetSpec":
        """Rebuild from :meth:`to_json` output; unknown keys are a :class:`ValueError`."""
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown network hyperparameters: {', '.join(sorted(unknown))}")
        d = dict(d)
        d["axis_sizes"] = tuple(int(a) for a in d.get("axis_sizes", ()))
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


class Generator(nn.Module):
    """G(x, s'): style-conditioned sequence-to-sequence mapping with a skip connection."""

    def __init__(self, spec: NetSpec) -> None:
        super().__init__()
        if spec.n_styles < 1:
            raise ValueError("the generator needs at least one style code entry")
        self.spec = spec
        self.trunk = Trunk(spec.n_controls + spec.n_styles, spec)
        self.out = nn.Linear(spec.hidden, spec.n_controls)
        if spec.extra.get("zero_out", False):
            # The trunk then adds nothing at the start: G begins as the skip (or its style path) alone.
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)
        self.style_out = bool(spec.extra.get("style_to_output", False))
        if self.style_out:
            self.recognise = nn.Linear(spec.hidden, spec.n_styles)
            # Zero-initialised (the trainer may set it from the data): the network starts as the paper's.
            self.style_shift = nn.Linear(spec.n_styles, spec.n_controls, bias=False)
            nn.init.zeros_(self.style_shift.weight)
        self.style_scale = self.style_out and bool(spec.extra.get("style_scale", False))
        affine = [int(c) for c in spec.extra.get("affine_columns", ())]
        if any(not 0 <= c < spec.n_controls for c in affine):
            raise ValueError(f"affine_columns {affine} outside the {spec.n_controls} controls")
        # Columns the trunk's residual does not reach (persistent=False: rebuilt from the spec).
        mask = torch.ones(spec.n_controls)
        mask[affine] = 0.0
        self.register_buffer("residual_mask", mask if affine else None, persistent=False)
        rest = spec.extra.get("affine_rest")
        if rest is not None and (not self.style_scale or len(rest) != len(affine)):
            raise ValueError("affine_rest needs style_scale and one rest value per affine column")
        # The rest pose (normalised) of the affine columns, which their gain scales about.
        pivot = None
        if rest is not None:
            pivot = torch.zeros(spec.n_controls)
            pivot[affine] = torch.as_tensor([float(r) for r in rest], dtype=torch.float32)
        self.register_buffer("affine_pivot", pivot, persistent=False)
        self.source_pool = str(spec.extra.get("source_pool", "frame")) if self.style_out else "frame"
        if self.source_pool not in SOURCE_POOLS:
            raise ValueError(f"unknown source_pool {self.source_pool!r}; known: {', '.join(SOURCE_POOLS)}")
        # Shift and gain per combination of labels (one per style of the product of the axes).
        self.combos = self.style_out and bool(spec.extra.get("style_combos", False))
        self.source_detach = self.style_out and bool(spec.extra.get("source_detach", False))
        if self.combos:
            self.style_shift = nn.Linear(n_combinations(spec.axis_sizes), spec.n_controls, bias=False)
            nn.init.zeros_(self.style_shift.weight)
        if self.style_scale:
            self.style_log_gain = nn.Linear(self.style_shift.in_features, spec.n_controls, bias=False)
            nn.init.zeros_(self.style_log_gain.weight)
        self.reader: VisemeClassifier | None = None
        self.viseme_causal = False
        self.state_size = spec.hidden
        """Numbers of streaming state per take (``h0 [1, B, state_size]``): the GRU's, and with a
        causal viseme path also V's GRU state, its last probabilities and a started flag."""
        path = spec.extra.get("viseme_path")
        if path is not None:
            self._build_viseme_path(dict(path))

    def _build_viseme_path(self, path: dict[str, Any]) -> None:
        """The frozen viseme reader and the per-combination viseme map (see the module doc)."""
        spec = self.spec
        if not (self.combos and self.style_scale):
            raise ValueError("viseme_path needs style_to_output, style_scale and style_combos")
        self.reader = VisemeClassifier(NetSpec.from_json(dict(path["reader"]))).eval()
        for p in self.reader.parameters():
            p.requires_grad_(False)
        self.viseme_context = int(path["context"])
        if self.viseme_context < 0:
            raise ValueError(f"viseme_path context must be >= 0 frames, got {self.viseme_context}")
        self.viseme_causal = bool(path.get("causal", False))
        if self.viseme_causal:
            if self.reader.lookahead:
                raise ValueError("a causal viseme path needs a causal viseme reader (lookahead 0)")
            n_hist = history_frames(self.viseme_context) * self.reader.spec.n_visemes
            self._state_parts = (spec.hidden, self.reader.spec.hidden, n_hist, 1)
            self.state_size = sum(self._state_parts)
        index = [int(i) for i in path["index"]]
        if len(index) != self.reader.spec.n_controls or any(not 0 <= i < spec.n_controls for i in index):
            raise ValueError("viseme_path index must give a column of G's controls for each control V reads")
        columns = torch.zeros(spec.n_controls)
        columns[[int(c) for c in path["columns"]]] = 1.0
        # From the spec, not the weights (persistent=False): how V reads G's normalised controls.
        self.register_buffer("reader_index", torch.as_tensor(index, dtype=torch.long), persistent=False)
        self.register_buffer("reader_scale", torch.as_tensor(path["scale"], dtype=torch.float32), persistent=False)
        self.register_buffer("reader_shift", torch.as_tensor(path["shift"], dtype=torch.float32), persistent=False)
        self.register_buffer("viseme_columns", columns, persistent=False)
        features = self.reader.spec.n_visemes * (2 * self.viseme_context + 1)
        outputs = self.style_shift.in_features * spec.n_controls
        hidden = int(path.get("hidden", 0))
        if hidden < 0:
            raise ValueError(f"viseme_path hidden must be >= 0 (0: a linear map), got {hidden}")
        self.viseme_map: nn.Module
        if hidden:
            self.viseme_map = VisemeMap(features, hidden, outputs)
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

    def _split_state(self, h0: torch.Tensor) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """A causal viseme path's streaming state ``[1, B, state_size]`` -> G's GRU state and the reader's."""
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
        if self.reader is not None and not self.viseme_causal and h0 is not None:
            raise ValueError("a generator with a viseme path reads frames ahead; it cannot stream from a state")
        reader_state = None
        if self.viseme_causal and h0 is not None:
            if h0.shape[-1] != self.state_size:
                raise ValueError(f"this generator's streaming state has {self.state_size} numbers per take, "
                                 f"got {h0.shape[-1]}")
            h0, reader_state = self._split_state(h0)
        code = style.to(x.dtype)
        s = code.unsqueeze(1).expand(-1, x.shape[1], -1)
        z, h_n = self.trunk(torch.cat([x, s], dim=-1), h0)
        residual = self.out(z) if self.residual_mask is None else self.out(z) * self.residual_mask
        y = x + residual
        if not self.style_out:
            return y, h_n, None
        logits = self.recognise(z)
        reader_next = None
        if self.source_pool == "sequence":
            # One source estimate for the whole sequence: a per-frame one wobbles on unseen takes,
            # and the shift B q and gain then wobble with it, adding motion the input never had.
            logits = logits.mean(dim=1, keepdim=True).expand_as(logits)
        probs = [torch.softmax(p, dim=-1) for p in split_axes(logits, self.spec.axis_sizes)]
        if self.source_detach:
            probs = [p.detach() for p in probs]
        if self.combos:
            q, s = combination_code(probs), combination_code(split_axes(s, self.spec.axis_sizes))
        else:
            q = torch.cat(probs, dim=-1)
        if not self.style_scale:
            return y + self.style_shift(s - q), h_n, logits
        # Bounded to a factor of e either way: a control nearly constant in one style must not explode.
        gain = torch.exp(self.style_log_gain(s - q).clamp(-1.0, 1.0))
        target_mean, source_mean = self.style_shift(s), self.style_shift(q)
        if self.reader is not None:
            features, reader_next = self._viseme_stream(x, reader_state)
            per_combo = self.viseme_map(features).unflatten(-1, (q.shape[-1], self.spec.n_controls))
            per_combo = per_combo * self.viseme_columns.to(per_combo.dtype)
            target_mean = target_mean + (s.unsqueeze(-1) * per_combo).sum(-2)
            source_mean = source_mean + (q.unsqueeze(-1) * per_combo).sum(-2)
        y = target_mean + gain * (x - source_mean) + residual
        if self.affine_pivot is not None:
            # Scaled about the rest pose and not shifted, a control that rests at 0 (a closed jaw)
            # keeps its closures and stays inside its range, so no clamp cuts its motion.
            about_rest = self.affine_pivot + gain * (x - self.affine_pivot)
            y = torch.where(self.residual_mask > 0, y, about_rest)
        if reader_next is not None:
            h_n = self._join_state(h_n, reader_next)
        return y, h_n, logits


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

    ``extra["lookahead"]`` (frames, optional) lets the output at frame t read the input up to
    t + k (the window's last frame repeated past its end), so a style whose lips lag or lead the
    audio by a few frames reads alike. It lives in the spec, so every user of V applies it; a V
    with lookahead reads whole windows and does not stream.
    """

    def __init__(self, spec: NetSpec) -> None:
        super().__init__()
        self.spec = spec
        self.trunk = Trunk(spec.n_controls, spec)
        self.out = nn.Linear(spec.hidden, spec.n_visemes)
        self.lookahead = int(spec.extra.get("lookahead", 0))
        if self.lookahead < 0:
            raise ValueError(f"lookahead must be >= 0 frames, got {self.lookahead}")

    def forward(self, x: torch.Tensor, h0: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``x [B, T, N]`` -> ``(logits [B, T, 16], h_n [1, B, H])``."""
        _check_input(x, self.spec.n_controls, "the viseme classifier")
        k = self.lookahead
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


def n_combinations(axis_sizes: tuple[int, ...]) -> int:
    """How many label combinations the axes make (the product of their sizes)."""
    n = 1
    for size in axis_sizes:
        n *= int(size)
    return n


def combination_code(per_axis: list[torch.Tensor]) -> torch.Tensor:
    """Per-axis codes ``[..., C_a]`` (one-hot or probabilities) -> the code of their label
    combinations ``[..., prod C_a]``, the outer product (first axis slowest); it sums to 1
    when each axis does, so blended codes blend the combinations."""
    out = per_axis[0]
    for p in per_axis[1:]:
        out = (out.unsqueeze(-1) * p.unsqueeze(-2)).flatten(-2)
    return out


def split_axes(logits: torch.Tensor, axis_sizes: tuple[int, ...]) -> list[torch.Tensor]:
    """Cut concatenated style logits ``[..., C]`` into one tensor per axis."""
    return list(torch.split(logits, list(axis_sizes), dim=-1))

