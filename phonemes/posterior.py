"""Per-frame viseme posteriors from CTC log-probabilities, with a chosen blank-frame policy.

A CTC recogniser is peaky: it spikes on one frame per phone and says "blank" elsewhere, so
taking each frame's argmax gives mostly blank. Two policies turn log-probabilities
``[frames, V]`` into viseme probabilities ``[frames, 16]``:

- ``hold`` (default): a frame whose most probable token is a phone (a spike) gets that frame's
  phone distribution (blank mass dropped, renormalised over phones, summed per viseme). A
  blank frame holds the last spike's distribution for at most ``hold_s`` seconds, and is
  ``sil`` beyond that, before the first spike, and where the audio is quieter than
  ``silence_db`` (dBFS RMS over the frame's 25 ms window): holding never carries a phone
  into silence.
- ``renorm``: every frame drops its blank mass and renormalises over phones, whatever the
  argmax says. Frames with (numerically) no phone mass are ``sil``.

Special tokens (``<s>``, ``</s>``, ``<unk>``) count as phones mapped to ``sil`` by
:mod:`facts.phonemes.viseme_map`. :func:`viseme_posterior` raises
:class:`~facts.toolkit.errors.FactsError` for an unknown policy or mismatched shapes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from facts.toolkit.errors import FactsError

from .frame_align import HOP, HOP_S, WINDOW
from .visemes import N_VISEMES, SIL

POLICIES = ("hold", "renorm")
FRAME_RATE = 1.0 / HOP_S
# Below exp(-23) ~ 1e-10 of phone mass a frame carries no phone information.
MIN_PHONE_LOGPROB = -23.0


@dataclass(frozen=True)
class PosteriorOptions:
    """How blank frames are treated; see the module docstring. Recorded in provenance."""

    policy: str = "hold"
    hold_s: float = 0.25
    silence_db: float | None = -60.0

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise FactsError(f"unknown blank policy {self.policy!r}; choose one of {', '.join(POLICIES)}")
        if not self.hold_s >= 0:
            raise FactsError(f"--hold must be >= 0 seconds, got {self.hold_s}")

    def as_dict(self) -> dict[str, object]:
        """Plain values for provenance."""
        return asdict(self)


def frame_energy_db(samples: np.ndarray, n_frames: int, block: int = 1 << 16) -> np.ndarray:
    """RMS level in dBFS of each 50 Hz frame's window ``[320n, 320n + 400)`` (16 kHz audio).

    Works block by block, so memory stays bounded for long audio.
    """
    out = np.empty(n_frames, dtype=np.float64)
    for start in range(0, n_frames, block):
        stop = min(start + block, n_frames)
        seg = np.asarray(samples[start * HOP : (stop - 1) * HOP + WINDOW], dtype=np.float64)
        csum = np.concatenate([[0.0], np.cumsum(seg * seg)])
        offs = np.arange(stop - start) * HOP
        ms = (csum[offs + WINDOW] - csum[offs]) / WINDOW
        out[start:stop] = 10.0 * np.log10(np.maximum(ms, 1e-20))
    return out


def _phone_distribution(log_probs: np.ndarray, ids: np.ndarray, blank: int, block: int = 4096) -> np.ndarray:
    """Per-frame viseme distribution over phones only (``sil`` where there is no phone mass).

    Works in blocks of frames so the float64 temporaries stay small for long audio.
    """
    n = log_probs.shape[0]
    groups = [np.flatnonzero(ids == v) for v in range(N_VISEMES)]
    vis = np.zeros((n, N_VISEMES), dtype=np.float64)
    for s in range(0, n, block):
        lp = np.array(log_probs[s : s + block], dtype=np.float64)
        lp[:, blank] = -np.inf
        top = lp.max(axis=1, keepdims=True)
        has_phone = top[:, 0] > MIN_PHONE_LOGPROB
        p = np.exp(lp - np.where(np.isfinite(top), top, 0.0))
        out = vis[s : s + block]
        for v, cols in enumerate(groups):
            if cols.size:
                out[:, v] = p[:, cols].sum(axis=1)
        out /= np.maximum(out.sum(axis=1, keepdims=True), 1e-300)
        out[~has_phone] = 0.0
        out[~has_phone, SIL] = 1.0
    return vis


def viseme_posterior(
    log_probs: np.ndarray,
    token_ids: np.ndarray,
    blank: int,
    options: PosteriorOptions = PosteriorOptions(),
    energy_db: np.ndarray | None = None,
) -> np.ndarray:
    """Viseme probabilities float32 ``[frames, 16]`` (rows sum to 1) from ``log_probs [frames, V]``.

    ``token_ids`` is the viseme of each token (:func:`facts.phonemes.viseme_map.token_visemes`),
    ``blank`` the CTC blank's index, ``energy_db`` each frame's level for the silence floor.
    """
    log_probs = np.asarray(log_probs)
    if log_probs.ndim != 2 or log_probs.shape[1] != len(token_ids):
        raise FactsError(f"log-probabilities must be [frames, {len(token_ids)}], got {log_probs.shape}")
    n = log_probs.shape[0]
    if n == 0:
        return np.zeros((0, N_VISEMES), dtype=np.float32)
    dist = _phone_distribution(log_probs, np.asarray(token_ids), blank)
    if options.policy == "renorm":
        return dist.astype(np.float32)
    frames = np.arange(n)
    spike = log_probs.argmax(axis=1) != blank
    last = np.maximum.accumulate(np.where(spike, frames, -1))
    max_gap = int(round(options.hold_s * FRAME_RATE))
    keep = (last >= 0) & (frames - last <= max_gap)
    if options.silence_db is not None and energy_db is not None:
        if len(energy_db) != n:
            raise FactsError(f"energy has {len(energy_db)} frames, log-probabilities {n}")
        keep &= spike | (np.asarray(energy_db) >= options.silence_db)
    out = np.zeros((n, N_VISEMES), dtype=np.float32)
    out[:, SIL] = 1.0
    out[keep] = dist[last[keep]]
    return out
