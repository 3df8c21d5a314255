"""Style transfer by statistics alone: the mean offset, moment matching and spectral matching.

For a take ``x [T, N]`` in a source style sent to a target style, with the training statistics
of :class:`~facts.statistics.fit.StyleStatistics` (each style given as ``{axis: label}``; an axis
left out is pooled over):

- ``offset``: ``x + mu_t - mu_s``, the mean per-control difference between the styles;
- ``moments``: ``(x - mu_s) / sd_s * sd_t + mu_t`` per control (a control that does not move in
  the source style is shifted, not scaled);
- ``spectral``: the take's motion first reshaped by a zero-phase filter whose gain is the ratio of
  the target and source styles' mean power spectra (:mod:`facts.statistics.spectra`: shape only,
  no change of size), then moment matching. It moves how the face moves (a style's quick glances
  or slow brows), which the other two cannot.

With a ``reference`` take (the same performer in a known style, e.g. their neutral take), the
source and target moments are this performer's: the reference's own mean and spread, moved by the
training styles' difference from the reference's style, so that a performer the statistics never
saw is moved relative to their own face rather than to the training performers' average (the
offset is unchanged by it). ``strength`` scales the change (0: the input, 1: the method).

Every output is clipped to the range the training takes and the input span together (with a
reference, to the rig's own range only: the training range is the training performers'), and
with a lip-gap model is closure-safe (:func:`facts.statistics.closure.keep_closures`: a share per
frame over every lip-gap control, or another :class:`~facts.statistics.closure.ClosureKeeping`,
such as one share per take on the speech controls). The evaluation's
baselines, ``facts transfer --method`` and the benchmarks all call :func:`transfer_by_statistics`,
so each method has one definition.

Raises :class:`~facts.toolkit.errors.FactsError` for an unknown method or style, or frames that
do not fit the statistics.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from facts.toolkit.errors import FactsError

from .closure import ClosureKeeping
from .fit import StyleMoments, StyleStatistics
from .spectra import shaping_gain, zero_phase_filter

METHODS: tuple[str, ...] = ("offset", "moments", "spectral")
_MIN_SD = 1e-6  # below this a control counts as still in a style


def _gain(source: StyleMoments, target: StyleMoments) -> np.ndarray:
    return np.where(source.sd > _MIN_SD, target.sd / np.maximum(source.sd, _MIN_SD), 1.0)


def _on_reference(m: StyleMoments, ref: StyleMoments, ref_mean: np.ndarray, ref_sd: np.ndarray) -> StyleMoments:
    """Style ``m``'s moments for a performer whose frames in the reference style have ``ref_mean`` and ``ref_sd``."""
    sd = np.where(ref.sd > _MIN_SD, ref_sd * m.sd / np.maximum(ref.sd, _MIN_SD), m.sd)
    return StyleMoments(ref_mean + (m.mean - ref.mean), sd, m.spectrum, m.frames, m.segments)


def transfer_by_statistics(
    x: np.ndarray,
    stats: StyleStatistics,
    source: Mapping[str, str],
    target: Mapping[str, str],
    method: str,
    reference: np.ndarray | None = None,
    reference_style: Mapping[str, str] | None = None,
    strength: float = 1.0,
    closures: bool | ClosureKeeping = True,
) -> np.ndarray:
    """``x [T, N]`` (raw units, the statistics' controls) sent from ``source`` to ``target`` by ``method``.

    Styles are ``{axis: label}`` by name (:func:`transfer_by_indices` takes indices). ``reference
    [R, N]`` with ``reference_style`` gives the performer's own moments (module doc); ``closures``
    keeps closed lips closed when the statistics carry a lip-gap model: True a share per frame over
    every lip-gap control, a :class:`~facts.statistics.closure.ClosureKeeping` its way. Returns float32.
    """
    return transfer_by_indices(x, stats, stats.indices(source), stats.indices(target), method, reference,
                               None if reference_style is None else stats.indices(reference_style), strength, closures)


def style_moments(
    stats: StyleStatistics, source: Mapping[int, int], target: Mapping[int, int]
) -> tuple[StyleMoments, StyleMoments, set[int]]:
    """The source and target moments a transfer maps between, and the axes that change.

    The whole given styles when both were seen in training (an actor's own emotions), else each
    pooled over what does not change (every actor's sad frames against every actor's happy ones).
    """
    changed = {a for a in set(source) | set(target) if source.get(a) != target.get(a)}
    if set(source) == set(target) and stats.seen(source) and stats.seen(target):
        return stats.moments(source), stats.moments(target), changed
    return (stats.moments({a: v for a, v in source.items() if a in changed}),
            stats.moments({a: v for a, v in target.items() if a in changed}), changed)


def transfer_by_indices(
    x: np.ndarray,
    stats: StyleStatistics,
    source: Mapping[int, int],
    target: Mapping[int, int],
    method: str,
    reference: np.ndarray | None = None,
    reference_style: Mapping[int, int] | None = None,
    strength: float = 1.0,
    closures: bool | ClosureKeeping = True,
) -> np.ndarray:
    """:func:`transfer_by_statistics` with styles as ``{axis index: label index}``."""
    if method not in METHODS:
        raise FactsError(f"unknown method {method!r}; methods: {', '.join(METHODS)}")
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or x.shape[1] != len(stats.controls):
        raise FactsError(f"frames of shape {x.shape} do not fit statistics of {len(stats.controls)} controls")
    ms, mt, changed = style_moments(stats, source, target)
    if not changed:
        return x.astype(np.float32)
    if reference is not None:
        if reference_style is None:
            raise FactsError("a reference take needs its style (e.g. emotion=neutral)")
        ref = np.asarray(reference, np.float64)
        if ref.ndim != 2 or ref.shape[1] != x.shape[1] or len(ref) < 2:
            raise FactsError(f"a reference take of shape {ref.shape} does not fit frames of shape {x.shape}")
        ms = stats.moments({a: v for a, v in source.items() if a in changed})
        mt = stats.moments({a: v for a, v in target.items() if a in changed})
        rs = stats.moments({a: v for a, v in reference_style.items() if a in changed})
        ms = _on_reference(ms, rs, ref.mean(0), ref.std(0))
        mt = _on_reference(mt, rs, ref.mean(0), ref.std(0))
    if method == "offset":
        y = x + (mt.mean - ms.mean)
    else:
        motion = x - ms.mean
        if method == "spectral":
            motion = zero_phase_filter(x, shaping_gain(ms.spectrum, mt.spectrum)) + (x.mean(0) - ms.mean)
        y = motion * _gain(ms, mt) + mt.mean
    y = x + float(strength) * (y - x)
    if reference is None:
        y = np.clip(y, np.minimum(stats.low, x.min(0)), np.maximum(stats.high, x.max(0)))
    elif stats.value_range is not None:
        # the training range is the training performers'; another performer keeps only the rig's own limits
        y = np.clip(y, *stats.value_range)
    if closures and stats.lip_gap is not None:
        keeping = closures if isinstance(closures, ClosureKeeping) else ClosureKeeping.per_frame(stats.controls)
        y = keeping.apply(x, y, stats.lip_gap, stats.controls, stats.fps)
    return y.astype(np.float32)
