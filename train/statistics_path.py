"""The generator's statistics path: G as a learned correction on top of closure-safe moment matching.

With ``net.base = "moments"`` (:class:`facts.train.networks.GeneratorOptions`) the generator is told
the take's own style as well as the target (its style input is ``[source code, target code]``) and
starts from what the statistics alone would do: per-control moment matching between the two
styles' training moments, per combination of labels (:class:`MomentBase`, frozen at the training
split, the same map as ``facts transfer --method moments``), clipped to the training range widened
to the input's own span, as that method is (a performer whose face reaches beyond the training
takes' is not flattened to theirs). Its
trunk reads the input and that base and adds a residual, so training can only add to the best
statistic: where the data shows no more, G stays the statistic. The pieces:

- :class:`MomentBase`: the moment-matching map between codes (one-hot or blended), with
  ``net.mouth_gain_floor`` a least gain on the mouth's speech controls;
- :func:`box_smooth`: a centred moving average along time (the residual is smoothed over a few
  frames, so a critic cannot be satisfied with frame-to-frame noise);
- :func:`still_share`: with ``net.still_only``, the residual reaches only the controls that are
  still in the input (raw spread under ``net.still_below``, 1e-4 by default, fading out by ten
  times that): every control that moves
  keeps exactly the statistic's transfer, its motion the input's, and G gives motion only where the
  input has none (a neutral face's unused gaze or brows, in the target style's manner); that motion
  is ``tanh``-bounded by the target style's own spread of the control and has no mean of its own,
  so the statistic sets every level;
- :func:`keep_jitter`: with ``net.keep_jitter``, at transfer time only, the output's fast band
  (the output minus its binomial smoothing over a few frames) scaled over the take so that its
  jitter (mean absolute second difference) is the input's, by one gain for the whole take in the
  rig's units (``net.jitter_scope = "take"``) or a gain per control (``"control"``): the transfer
  keeps how crisply the performance moves frame to frame, whatever the style does to its slower
  motion;
- :meth:`MomentBase.from_take`: with ``net.speech_from_take``, at transfer time only, the speech
  controls moved from the take's own moments over time to the target style's (moment matching
  from the source style's training moments clips a take whose jaw sits lower than those takes'
  still, and the mouth stops speaking);
- :class:`ClosureKeeper`: the output's closed lips kept closed where the input's are
  (:func:`facts.statistics.closure.keep_closures`, in normalised units).

:func:`jitter_band` is ``keep_jitter``'s smoothing in frames at a frame rate; :func:`combination_code`
the code of label combinations from per-axis codes; :func:`clip_to_span`
the statistics' clip (the training range widened to the input's span), also the export's for such a G.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from facts.statistics.closure import CLOSED_GAP, MARGIN, keep_closures

#: Raw spread (over a take or window) under which a control is still by default: from ten times that
#: it moves (1e-3, the evaluation's threshold for a control whose correlation with the input counts).
STILL = 1e-4
_MOVES_OVER_STILL = 10.0
_MIN_SD = 1e-6
#: The most :func:`keep_jitter` scales a control's fast band by: a transfer to a calmer style can
#: shrink the band tenfold, and a bound keeps an output the style holds nearly still from being
#: blown up into the input's noise.
JITTER_MAX_GAIN = 16.0
#: The least share of the larger of the two styles' spreads that :meth:`MomentBase.from_take` counts a
#: take's own spread as, so its gain is at most 4 times the target's spread over the source's.
TAKE_SPREAD_FLOOR = 0.25
_JITTER_STEPS = 24  # bisection steps: the gain to within 16 / 2**24
_STILL_JITTER = 1e-7  # mean |second difference| of a control held still (float32 rounding), normalised units


def combination_code(per_axis: list[torch.Tensor]) -> torch.Tensor:
    """Per-axis codes ``[..., C_a]`` (one-hot or probabilities) -> the code of their label
    combinations ``[..., prod C_a]``, the outer product (first axis slowest); it sums to 1
    when each axis does, so blended codes blend the combinations."""
    out = per_axis[0]
    for p in per_axis[1:]:
        out = (out.unsqueeze(-1) * p.unsqueeze(-2)).flatten(-2)
    return out


def box_smooth(r: torch.Tensor, frames: int) -> torch.Tensor:
    """``r [B, T, N]`` averaged over a centred window of ``frames`` (odd; the ends repeated)."""
    if frames <= 1 or r.shape[1] < 2:
        return r
    b, t, n = r.shape
    z = r.transpose(1, 2).reshape(b * n, 1, t)
    z = nn.functional.pad(z, (frames // 2, frames // 2), mode="replicate")
    return nn.functional.avg_pool1d(z, frames, 1).reshape(b, n, t).transpose(1, 2)


def binomial_smooth(r: torch.Tensor, frames: int) -> torch.Tensor:
    """``r [B, T, N]`` smoothed along time by the binomial weights of ``frames`` taps (odd; the ends
    repeated): 5 taps weigh 1, 4, 6, 4, 1."""
    if frames <= 1 or r.shape[1] < 2:
        return r
    half = frames // 2
    b, t, n = r.shape
    z = nn.functional.pad(r.transpose(1, 2).reshape(b * n, 1, t), (half, half), mode="replicate")
    weights = [math.comb(frames - 1, k) / 2 ** (frames - 1) for k in range(frames)]
    out = sum(w * z[..., k : k + t] for k, w in enumerate(weights))
    return out.reshape(b, n, t).transpose(1, 2)


def _second_difference(r: torch.Tensor) -> torch.Tensor:
    return r[:, 2:] - 2.0 * r[:, 1:-1] + r[:, :-2]


def jitter_band(fps: float) -> int:
    """The frames of :func:`keep_jitter`'s smoothing at ``fps``: 5 at 60 fps, 3 at 25 or 30 (odd, at least 3)."""
    return 2 * max(1, round(2 * fps / 60)) + 1


def keep_jitter(x: torch.Tensor, y: torch.Tensor, frames: int, weights: torch.Tensor | None = None,
                bounds: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """``y [B, T, N]`` (a transfer of ``x``, same units) with its fast band, ``y`` minus its
    :func:`binomial_smooth` over ``frames``, scaled by a gain in ``[0, JITTER_MAX_GAIN]`` found by
    bisection so that the mean absolute second difference over time is ``x``'s (as near as the
    gain's range allows).

    Without ``weights`` the gain is per control; a control still in the input or in the output keeps
    ``y`` as it is (the input has no jitter to give back, or the output holds it still on purpose).
    With ``weights [N]`` (each control's raw units per unit of ``x``) one gain scales every control
    of a take, so that the take's jitter in raw units, over all its controls, is the input's: the
    frame-to-frame crispness comes back while how it is shared among the controls stays the style's.
    With ``bounds`` (the training range ``low, high [N]``) the jitter is read after the clip the
    output gets (:func:`clip_to_span`), so what the clip takes off a control resting at its bound
    is given back too; the result itself is left for that clip.
    """
    if x.shape[1] < 3:
        return y
    fast = y - binomial_smooth(y, frames)
    slow = y - fast

    def jitter(r: torch.Tensor) -> torch.Tensor:
        if bounds is not None:
            r = clip_to_span(r, x, bounds[0].to(r.dtype), bounds[1].to(r.dtype))
        per_control = _second_difference(r).abs().mean(dim=1, keepdim=True)
        if weights is None:
            return per_control
        return (per_control * weights.to(r.dtype)).sum(dim=2, keepdim=True)

    want = jitter(x)
    low = torch.zeros_like(want)
    high = torch.full_like(want, JITTER_MAX_GAIN)
    for _ in range(_JITTER_STEPS):
        gain = 0.5 * (low + high)
        over = jitter(slow + gain * fast) > want
        high = torch.where(over, gain, high)
        low = torch.where(over, low, gain)
    gain = 0.5 * (low + high)
    still = _STILL_JITTER if weights is None else _STILL_JITTER * weights.to(y.dtype).sum()
    d_fast = _second_difference(fast).abs().mean(dim=1, keepdim=True)
    fast_jitter = d_fast if weights is None else (d_fast * weights.to(y.dtype)).sum(dim=2, keepdim=True)
    moving = (want > still) & (fast_jitter > still)
    gain = torch.where(moving, gain, torch.ones_like(gain))
    return y + (gain - 1.0) * fast


def still_share(x: torch.Tensor, raw_std: torch.Tensor, still: float = STILL) -> torch.Tensor:
    """Per window and control, how still ``x [B, T, N]`` (normalised; ``raw_std`` turns its spread to
    raw units) is: 1 for a spread under ``still``, 0 from ten times that (by default 1e-3, the
    evaluation's "moves"), log-linear between; ``[B, 1, N]``."""
    if x.shape[1] < 2:
        return torch.ones_like(x[:, :1])
    spread = (x.std(dim=1, keepdim=True) * raw_std.to(x.dtype)).clamp_min(1e-12)
    moving = (torch.log10(spread) - math.log10(still)) / math.log10(_MOVES_OVER_STILL)
    return 1.0 - moving.clamp(0.0, 1.0)


def clip_to_span(y: torch.Tensor, x: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """``y [B, T, N]`` clipped per control to ``[low, high]`` widened to the input ``x``'s own span
    over time, as the statistics clip (units of ``x``; ONNX Clip takes scalar bounds only, so Min and Max)."""
    high = torch.maximum(high, x.amax(dim=1, keepdim=True))
    low = torch.minimum(low, x.amin(dim=1, keepdim=True))
    return torch.maximum(torch.minimum(y, high), low)


class MomentBase(nn.Module):
    """Per-control moment matching between label combinations, in normalised units.

    ``mean`` and ``sd`` ``[K, N]`` hold each combination's training moments (a persistent buffer:
    saved with the weights, set by the trainer); ``low`` and ``high`` the training range;
    ``gain_floor`` ``[N]`` the least gain each control gets (``net.mouth_gain_floor``; derived from
    the options, so not kept in checkpoints).
    """

    def __init__(self, n_controls: int, axis_sizes: tuple[int, ...], gain_floor: tuple[float, ...] = ()) -> None:
        super().__init__()
        self.axis_sizes = tuple(int(a) for a in axis_sizes)
        k = math.prod(self.axis_sizes)
        self.register_buffer("mean", torch.zeros(k, n_controls))
        self.register_buffer("sd", torch.ones(k, n_controls))
        self.register_buffer("low", torch.full((n_controls,), -1e4))
        self.register_buffer("high", torch.full((n_controls,), 1e4))
        floor = torch.tensor(gain_floor if gain_floor else (0.0,) * n_controls)
        self.register_buffer("gain_floor", floor, persistent=False)

    def _moments(self, code: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        w = combination_code(list(torch.split(code, list(self.axis_sizes), dim=-1))).to(self.mean.dtype)
        return w @ self.mean, w @ self.sd

    def spread(self, code: torch.Tensor) -> torch.Tensor:
        """The standard deviation ``[B, N]`` (normalised) of each control in the style of ``code [B, C]``."""
        return self._moments(code)[1]

    def from_take(self, x: torch.Tensor, source: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """``x [B, T, N]`` moved from its own moments over time to those of code ``target``: every
        control comes out with the target style's training mean and spread whatever level the take
        sits at, so a take whose level the source style's training takes do not share is not clipped
        still. The take's spread counts as at least :data:`TAKE_SPREAD_FLOOR` of the larger of the two
        styles' (a control that barely moves is not blown up into the target's spread); clipped as
        :meth:`forward` clips."""
        _, ss = self._moments(source)
        mt, st = self._moments(target)
        floor = (torch.maximum(ss, st) * TAKE_SPREAD_FLOOR).unsqueeze(1).to(x.dtype)
        spread = torch.maximum(x.std(dim=1, keepdim=True, correction=0), floor).clamp_min(_MIN_SD)
        y = (x - x.mean(dim=1, keepdim=True)) / spread * st.unsqueeze(1).to(x.dtype) + mt.unsqueeze(1).to(x.dtype)
        return clip_to_span(y, x, self.low.to(x.dtype), self.high.to(x.dtype))

    def forward(self, x: torch.Tensor, source: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """``x [B, T, N]`` moved from codes ``source`` to ``target`` ``[B, C]``, clipped to the training
        range and ``x``'s own span together."""
        ms, ss = self._moments(source)
        mt, st = self._moments(target)
        gain = torch.where(ss > _MIN_SD, st / ss.clamp_min(_MIN_SD), torch.ones_like(ss))
        gain = torch.maximum(gain, self.gain_floor.to(gain.dtype))
        y = (x - ms.unsqueeze(1).to(x.dtype)) * gain.unsqueeze(1).to(x.dtype) + mt.unsqueeze(1).to(x.dtype)
        return clip_to_span(y, x, self.low.to(x.dtype), self.high.to(x.dtype))


class ClosureKeeper(nn.Module):
    """Closed lips kept closed (see the module doc); ``coef`` and ``offset`` are the lip gap in
    normalised units (persistent buffers, set by the trainer from the face mesh); ``spread`` the
    frames over which a correction fades in and out; ``quantile`` (> 0) one share for the whole take;
    ``columns`` the controls blended back (``net.closure_group``; empty: every lip-gap control)."""

    def __init__(self, n_controls: int, spread: float, quantile: float = 0.0, columns: tuple[int, ...] = ()) -> None:
        super().__init__()
        self.spread = float(spread)
        self.quantile = float(quantile)
        self.register_buffer("coef", torch.zeros(n_controls))
        self.register_buffer("offset", torch.zeros(()))
        # Which controls are blended back (net.closure_group); derived from the options, so not kept in checkpoints.
        blend = torch.zeros(n_controls, dtype=torch.bool)
        blend[list(columns)] = True
        self.register_buffer("blend", blend if columns else None, persistent=False)

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        # keep_closures reads the spread in frames at 60 fps: at that rate it is this spread's own.
        return keep_closures(x, y, self.coef.to(y.dtype), float(self.offset), CLOSED_GAP, MARGIN, self.spread, 60.0,
                             self.quantile, self.blend)
