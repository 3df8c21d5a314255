"""From the recogniser's 50 Hz frames to the animation's frames: times and linear interpolation.

Time conventions (both measured from the start of the audio as given to the recogniser,
after any ``--offset`` padding or trimming):

- recogniser frame ``n`` covers samples ``[320n, 320n + 400)`` at 16 kHz and stands for its
  window centre, ``0.020 n + 0.0125`` s (:func:`recogniser_frame_times`);
- animation frame ``i`` is at ``i / fps`` (:func:`animation_frame_times`, as
  :meth:`facts.toolkit.clip.Clip.frame_times`).

Values are interpolated linearly between the two nearest recogniser frames (as in the paper)
and held at the first/last frame beyond the ends. Interpolated log-probabilities are
renormalised (log-softmax) and floored at :data:`facts.phonemes.aligned.LOG_FLOOR`;
interpolated viseme probabilities stay normalised because they are convex combinations.
Work is done in blocks of rows so memory stays bounded. Raises
:class:`~facts.toolkit.errors.FactsError` for mismatched shapes.
"""

from __future__ import annotations

import numpy as np

from facts.toolkit.errors import FactsError

from .aligned import LOG_FLOOR
from .visemes import N_VISEMES, SIL

#: The recogniser's audio rate and its front end's geometry: frame n covers samples
#: ``[HOP * n, HOP * n + WINDOW)`` (the product of the conv strides, and the receptive field).
RATE = 16000
HOP = 320
WINDOW = 400
HOP_S = HOP / RATE
CENTRE_S = WINDOW / 2 / RATE
BLOCK = 4096


def n_recogniser_frames(n_samples: int) -> int:
    """Frames a wav2vec2 front end gives for ``n_samples``: ``floor((n - 400) / 320) + 1``, or 0."""
    return 0 if n_samples < WINDOW else (n_samples - WINDOW) // HOP + 1


def recogniser_frame_times(n_frames: int) -> np.ndarray:
    """The instant each 50 Hz frame stands for: its window centre, ``0.020 n + 0.0125`` s."""
    return np.arange(n_frames, dtype=np.float64) * HOP_S + CENTRE_S


def animation_frame_times(n_frames: int, fps: float) -> np.ndarray:
    """Animation frame ``i`` at ``i / fps`` seconds."""
    return np.arange(n_frames, dtype=np.float64) / float(fps)


def _weights(src_times: np.ndarray, dst_times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left index, right index and right weight for linear interpolation, clamped at the ends."""
    n = len(src_times)
    right = np.clip(np.searchsorted(src_times, dst_times, side="right"), 1, max(n - 1, 1))
    left = right - 1
    if n == 1:
        return np.zeros(len(dst_times), np.int64), np.zeros(len(dst_times), np.int64), np.zeros(len(dst_times))
    span = src_times[right] - src_times[left]
    w = np.clip((dst_times - src_times[left]) / span, 0.0, 1.0)
    return left, right, w


def interpolate_rows(values: np.ndarray, src_times: np.ndarray, dst_times: np.ndarray) -> np.ndarray:
    """Rows of ``values [F, K]`` (at increasing ``src_times``) linearly interpolated at ``dst_times``."""
    values = np.asarray(values)
    if values.ndim != 2 or values.shape[0] != len(src_times) or len(src_times) == 0:
        raise FactsError(f"cannot interpolate values {values.shape} at {len(src_times)} source times")
    left, right, w = _weights(np.asarray(src_times, np.float64), np.asarray(dst_times, np.float64))
    out = np.empty((len(dst_times), values.shape[1]), dtype=np.float32)
    for s in range(0, len(dst_times), BLOCK):
        sl = slice(s, s + BLOCK)
        ww = w[sl, None]
        out[sl] = (1.0 - ww) * values[left[sl]] + ww * values[right[sl]]
    return out


def log_softmax_floor(x: np.ndarray, *, in_place: bool = False) -> np.ndarray:
    """Row-wise log-softmax of float32 ``x`` (of a copy unless ``in_place``), floored at ``LOG_FLOOR``."""
    x = x if in_place and x.dtype == np.float32 else np.array(x, dtype=np.float32)
    for s in range(0, x.shape[0], BLOCK):
        blk = x[s : s + BLOCK].astype(np.float64)
        m = blk.max(axis=1, keepdims=True)
        blk -= m + np.log(np.exp(blk - m).sum(axis=1, keepdims=True))
        x[s : s + BLOCK] = np.maximum(blk, LOG_FLOOR)
    return x


def logprobs_at(log_probs: np.ndarray, dst_times: np.ndarray, blank: int) -> np.ndarray:
    """50 Hz log-probabilities ``[F, V]`` at ``dst_times``; with ``F == 0``, certain blank."""
    if log_probs.shape[0] == 0:
        out = np.full((len(dst_times), log_probs.shape[1]), LOG_FLOOR, dtype=np.float32)
        out[:, blank] = 0.0
        return out
    return log_softmax_floor(interpolate_rows(log_probs, recogniser_frame_times(log_probs.shape[0]), dst_times),
                             in_place=True)


def visemes_at(viseme_probs: np.ndarray, dst_times: np.ndarray) -> np.ndarray:
    """50 Hz viseme probabilities ``[F, 16]`` at ``dst_times``; with ``F == 0``, all ``sil``."""
    if viseme_probs.shape[0] == 0:
        out = np.zeros((len(dst_times), N_VISEMES), dtype=np.float32)
        out[:, SIL] = 1.0
        return out
    out = interpolate_rows(viseme_probs, recogniser_frame_times(viseme_probs.shape[0]), dst_times)
    out /= out.sum(axis=1, keepdims=True)
    return out
