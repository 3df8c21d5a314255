"""Statistical style judges: linear classifiers of a take's per-second statistics, of another family than E.

A style classifier E of the project's own make (a GRU network) and a generator trained against a
critic of the same make can agree with each other for reasons a viewer would not share. These
judges are of another family: a multinomial logistic regression (L2-regularised, fitted by
L-BFGS, deterministic) over per-window features, fitted on the training split only. Three feature
families (:data:`FAMILIES`):

- ``levels``: per control, the window's mean and standard deviation (where the face sits and how
  much it moves);
- ``dynamics``: per control, the window's autocorrelation at lags of 2, 6 and 15 frames at 60 fps
  (scaled to the data's rate) and the spread of its frame-to-frame velocity over the spread of
  the signal. Each is unchanged by adding a constant to a control or multiplying it by one, so no
  offset or gain can move this judge: only a change of how the face moves does. A control still
  within a window gives zeros;
- ``spectrum``: per control, the share of the window's motion (its variance about its mean) in
  each band of :data:`BANDS_HZ`, the mean absolute velocity over its spread (smooth sweeps against
  sudden jumps) and how often the velocity changes sign per second. Blind to offsets and gains as
  ``dynamics`` is, but it reads the motion's spectrum and the shape of its velocity rather than a
  few autocorrelations: a check on the dynamics judge by other features (spectral matching, which
  shapes the spectrum, is judged by what it changes; a generator tuned against the dynamics judge
  is judged by what it was not).

Windows are one second long, without overlap. Features are standardised by their spread over the
training windows, but by no less than :data:`SCALE_FLOOR` of the median spread of the judge's
features, so that a control at rest in every training take cannot decide a take. A take is judged
as the label whose mean probability over its windows is highest. When each take has a performer reference (the same
performer's take in a reference style, or their mean over all their takes), the features are
taken relative to the reference's (levels: the difference; dynamics: the difference), so the
judge reads the style and not the performer.

- :func:`features` computes one family's features of a take;
- :class:`StatisticalJudge` fits one judge for one style axis (:meth:`StatisticalJudge.fit`) and
  judges takes (:meth:`StatisticalJudge.judge`, :meth:`StatisticalJudge.probabilities`).

Raises :class:`~facts.toolkit.errors.FactsError` when there is too little to fit on (fewer than
two labels, or a take shorter than a window).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from facts.toolkit.errors import FactsError

FAMILIES: tuple[str, ...] = ("levels", "dynamics", "spectrum")
#: Autocorrelation lags of the dynamics features, in frames at 60 fps.
LAGS_60FPS: tuple[int, ...] = (2, 6, 15)
#: The spectrum features' bands in Hz (the last reaches the data's Nyquist frequency).
BANDS_HZ: tuple[tuple[float, float], ...] = ((1.0, 2.0), (2.0, 4.0), (4.0, 8.0), (8.0, float("inf")))
_STILL_SD = 1e-4  # a control whose spread within a window is below this is still there
_L2 = 1.0
#: A feature is standardised by at least this share of the median spread of its judge's features.
SCALE_FLOOR = 0.01


def _windows(x: np.ndarray, fps: float) -> np.ndarray:
    w = max(4, int(round(fps)))
    n = len(x) // w
    return np.asarray(x[: n * w], np.float64).reshape(n, w, x.shape[1])


def _spectrum(s: np.ndarray, moving: np.ndarray, fps: float) -> np.ndarray:
    """The spectrum family's features of mean-removed windows ``s [W, T, N]``."""
    power = np.abs(np.fft.rfft(s, axis=1)) ** 2
    hz = np.fft.rfftfreq(s.shape[1], 1.0 / fps)
    total = np.maximum(power[:, 1:].sum(1), 1e-300)
    out = [np.where(moving, power[:, (hz >= lo) & (hz < hi)].sum(1) / total, 0.0) for lo, hi in BANDS_HZ]
    vel = np.diff(s, axis=1)
    spread = vel.std(1)
    out.append(np.where(moving & (spread > 0), np.abs(vel).mean(1) / np.maximum(spread, 1e-300), 0.0))
    turns = (np.diff(np.sign(vel), axis=1) != 0).sum(1) * fps / max(1, vel.shape[1] - 1)
    out.append(np.where(moving, turns, 0.0))
    return np.concatenate(out, axis=1)


def features(x: np.ndarray, fps: float, family: str) -> np.ndarray:
    """Per-second features ``[windows, F]`` of ``x [T, N]`` for ``family`` (one of :data:`FAMILIES`)."""
    if family not in FAMILIES:
        raise FactsError(f"unknown judge family {family!r}; families: {', '.join(FAMILIES)}")
    s = _windows(np.asarray(x), fps)
    if family == "levels":
        return np.concatenate([s.mean(1), s.std(1)], axis=1)
    s = s - s.mean(1, keepdims=True)
    var = (s**2).mean(1)
    moving = var > _STILL_SD**2
    if family == "spectrum":
        return _spectrum(s, moving, fps)
    out = []
    for lag in LAGS_60FPS:
        k = min(max(1, int(round(lag * fps / 60.0))), s.shape[1] - 1)
        ac = (s[:, k:] * s[:, :-k]).mean(1) / np.maximum(var, 1e-18)
        out.append(np.where(moving, ac, 0.0))
    vel = np.diff(s, axis=1).std(1)
    out.append(np.where(moving, vel / np.maximum(np.sqrt(var), 1e-18), 0.0))
    return np.concatenate(out, axis=1)


def reference_features(takes: Sequence[np.ndarray], fps: float, family: str) -> np.ndarray:
    """The mean features ``[F]`` of a performer's reference take(s)."""
    rows = [features(t, fps, family) for t in takes]
    rows = [r for r in rows if len(r)]
    if not rows:
        raise FactsError("the reference takes are shorter than one judge window (one second)")
    return np.concatenate(rows).mean(0)


@dataclass
class StatisticalJudge:
    """A fitted judge of one style axis: its family, labels, feature scaling and weights."""

    family: str
    labels: tuple[str, ...]
    fps: float
    mean: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    bias: np.ndarray
    relative: bool

    @classmethod
    def fit(
        cls,
        takes: Sequence[tuple[int, np.ndarray]],
        labels: Sequence[str],
        fps: float,
        family: str,
        references: Sequence[np.ndarray] | None = None,
    ) -> StatisticalJudge:
        """Fit on ``takes``: ``(label index, frames [T, N])``; ``references``: one feature vector per take."""
        feats, ys = [], []
        for i, (label, frames) in enumerate(takes):
            f = features(frames, fps, family)
            if references is not None:
                f = f - references[i]
            feats.append(f)
            ys.append(np.full(len(f), int(label)))
        x = np.concatenate(feats) if feats else np.zeros((0, 0))
        y = np.concatenate(ys) if ys else np.zeros(0, int)
        if len(x) == 0 or len(set(y.tolist())) < 2:
            raise FactsError(f"the {family} judge needs training windows (one second each) of at least two labels")
        mean, spread = x.mean(0), x.std(0)
        # A control at rest in every training take (a tongue) has a spread of a millionth: standardised by
        # it, a held-out take that moves it by a thousandth would outweigh every other feature.
        scale = np.maximum(spread, SCALE_FLOOR * np.median(spread))
        scale = np.where(scale > 1e-9, scale, 1.0)
        z = torch.tensor((x - mean) / scale)
        target = torch.tensor(y)
        k = len(labels)
        w = torch.zeros(z.shape[1], k, dtype=torch.float64, requires_grad=True)
        b = torch.zeros(k, dtype=torch.float64, requires_grad=True)
        opt = torch.optim.LBFGS([w, b], max_iter=500, tolerance_grad=1e-9, line_search_fn="strong_wolfe")

        def loss() -> torch.Tensor:
            opt.zero_grad()
            value = torch.nn.functional.cross_entropy(z @ w + b, target) + _L2 * (w**2).sum() / len(target)
            value.backward()
            return value

        opt.step(loss)
        return cls(family, tuple(labels), float(fps), mean, scale, w.detach().numpy(), b.detach().numpy(),
                   references is not None)

    def probabilities(self, x: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
        """The mean probability of each label over the windows of take ``x`` ``[labels]``."""
        if self.relative and reference is None:
            raise FactsError(f"this {self.family} judge reads takes relative to a performer reference; give one")
        f = features(x, self.fps, self.family)
        if not len(f):
            raise FactsError(f"a take of {len(x)} frames is shorter than one judge window (one second)")
        if self.relative:
            f = f - reference
        logits = ((f - self.mean) / self.scale) @ self.weights + self.bias
        logits -= logits.max(1, keepdims=True)
        p = np.exp(logits)
        return (p / p.sum(1, keepdims=True)).mean(0)

    def judge(self, x: np.ndarray, reference: np.ndarray | None = None) -> str:
        """The label this judge gives take ``x``."""
        return self.labels[int(np.argmax(self.probabilities(x, reference)))]
