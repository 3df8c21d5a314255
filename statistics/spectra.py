"""Mean power spectra of rig controls, and the zero-phase filters that reshape one into another.

A style moves the face at its own pace (a fearful performer's glances are quick, a sad one's brows
drift); per control, that pace is the signal's power spectrum. This module offers:

- :func:`segment_length`: the FFT length for a frame rate, the power of two nearest 4 seconds;
- :class:`SpectrumSums`: running sums of Welch power spectra (Hann-windowed, mean-removed,
  half-overlapping segments) of any number of takes, per control; ``mean()`` gives the spectrum;
- :func:`shaping_gain`: the per-control gain ``sqrt(P_target / P_source)`` between two mean
  spectra, capped, with unit power gain over the source spectrum, so that a filter by it changes
  the shape of the motion and not its overall size (moment matching then sets the size);
- :func:`zero_phase_filter`: a take's mean-removed controls filtered by such a gain, with no delay
  (the take is mirrored at both ends and filtered whole in the frequency domain).

Raises :class:`ValueError` for arrays whose shapes do not fit together.
"""

from __future__ import annotations

import math

import numpy as np

#: Largest factor by which a shaping gain may raise or lower one frequency's amplitude.
MAX_GAIN = 4.0
_TINY = 1e-12


def segment_length(fps: float) -> int:
    """The FFT length for ``fps``: the power of two nearest 4 seconds of frames, at least 16."""
    if not math.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be a positive number, got {fps}")
    return max(16, 2 ** round(math.log2(4.0 * fps)))


class SpectrumSums:
    """Running sums of Welch power spectra of ``n`` controls with FFT length ``nfft``."""

    def __init__(self, n: int, nfft: int) -> None:
        self.nfft = int(nfft)
        self.total = np.zeros((self.nfft // 2 + 1, int(n)))
        self.segments = 0

    def add(self, x: np.ndarray) -> None:
        """Add the segments of one take ``x [T, n]``; a take shorter than ``nfft`` is one segment.

        The short segment is windowed at its own length and zero-padded, its power scaled by
        ``nfft / T`` so that it weighs like a full segment of the same signal.
        """
        x = np.asarray(x, np.float64)
        if x.ndim != 2 or x.shape[1] != self.total.shape[1]:
            raise ValueError(f"expected [frames, {self.total.shape[1]}], got {x.shape}")
        n = self.nfft
        if len(x) < 4:
            return
        if len(x) < n:
            seg = x - x.mean(0)
            w = np.hanning(len(x))[:, None]
            power = np.abs(np.fft.rfft(seg * w, n=n, axis=0)) ** 2
            self.total += power * (n / len(x)) / float((w**2).sum())
            self.segments += 1
            return
        w = np.hanning(n)[:, None]
        norm = float((w**2).sum())
        for start in range(0, len(x) - n + 1, n // 2):
            seg = x[start : start + n]
            seg = seg - seg.mean(0)
            self.total += np.abs(np.fft.rfft(seg * w, axis=0)) ** 2 / norm
            self.segments += 1

    def merge(self, other: SpectrumSums) -> None:
        """Add another accumulator's sums (same ``nfft`` and width)."""
        if other.total.shape != self.total.shape:
            raise ValueError(f"spectra of other shapes: {other.total.shape} vs {self.total.shape}")
        self.total += other.total
        self.segments += other.segments

    def mean(self) -> np.ndarray:
        """The mean power spectrum ``[nfft // 2 + 1, n]`` (zeros when nothing was added)."""
        return self.total / max(self.segments, 1)


def shaping_gain(source: np.ndarray, target: np.ndarray, cap: float = MAX_GAIN) -> np.ndarray:
    """Per-frequency, per-control amplitude gain taking spectrum ``source`` to ``target`` ``[F, N]``.

    ``sqrt(target / source)``, capped to ``[1/cap, cap]``, then scaled per control so that a signal
    with the source spectrum keeps its power (the filter reshapes, moment matching resizes). A
    control that does not move in either style gets gain 1 everywhere; the zero frequency (the
    mean, removed before filtering) is 1.
    """
    source, target = np.asarray(source, np.float64), np.asarray(target, np.float64)
    if source.shape != target.shape or source.ndim != 2:
        raise ValueError(f"spectra of other shapes: {source.shape} vs {target.shape}")
    gain = np.ones_like(source)
    s, t = source[1:], target[1:]  # the zero frequency is the mean, which is removed before filtering
    floor = _TINY + 1e-6 * np.maximum(s.max(0), t.max(0))
    g = np.clip(np.sqrt(np.maximum(t, floor) / np.maximum(s, floor)), 1.0 / cap, cap)
    for _ in range(8):  # rescale to unit power; the cap then bends it a little, so repeat
        power = (s * g**2).sum(0)
        scale = np.sqrt(np.where(power > _TINY, s.sum(0) / np.maximum(power, _TINY), 1.0))
        g = np.clip(g * scale, 1.0 / cap, cap)
    still = (s.sum(0) <= _TINY) | (t.sum(0) <= _TINY)
    g[:, still] = 1.0
    gain[1:] = g
    return gain


def zero_phase_filter(x: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """``x [T, N]`` minus its mean, filtered by ``gain [F, N]`` (frequencies ``0..fps/2``) with no delay.

    The take is mirrored by half its length at each end (so its ends do not ring), transformed
    whole, multiplied by the gain interpolated onto its own frequencies, and transformed back.
    """
    x = np.asarray(x, np.float64)
    gain = np.asarray(gain, np.float64)
    if x.ndim != 2 or gain.ndim != 2 or gain.shape[1] != x.shape[1]:
        raise ValueError(f"a gain of shape {gain.shape} does not fit frames of shape {x.shape}")
    t = len(x)
    z = x - x.mean(0)
    if t < 3:
        return z
    pad = min(t - 1, max(1, t // 2))
    padded = np.concatenate([z[pad:0:-1], z, z[-2 : -pad - 2 : -1]])
    spectrum = np.fft.rfft(padded, axis=0)
    f = np.fft.rfftfreq(len(padded))
    grid = np.linspace(0.0, 0.5, gain.shape[0])
    g = np.stack([np.interp(f, grid, gain[:, j]) for j in range(gain.shape[1])], axis=1)
    return np.fft.irfft(spectrum * g, n=len(padded), axis=0)[pad : pad + t]
