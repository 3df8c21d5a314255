"""G's viseme-conditioned style path (``net.viseme_path``): the style's mean depends on the visemes.

Per-control moment matching moves every frame of a take by one shift and gain per style, but
a style also changes *how* each mouth shape is made (a sad speaker opens less on open vowels, a
happy one's smile gives way on rounding). With ``net.viseme_path = GROUP`` the generator
carries a frozen copy of the viseme classifier V (the one driving the viseme loss) and, per
combination of style labels ``k``, a linear map ``M_k`` from V's viseme probabilities over
``net.viseme_context`` frames either side to ``GROUP``'s controls. The style path becomes

    y = B s' + M_s'(p) + gain * (x - B q - M_q(p)) + trunk residual,

with ``p`` V's probabilities on the input ``x`` (smoothed over 5 frames); ``B`` and ``gain``
are then the intercept and the spread of what the viseme map leaves. Started from the
training split (:func:`fit_viseme_path`, a ridge least-squares fit per combination), G's path
alone is "viseme-conditioned moment matching": what the source style makes of these visemes
is taken out, what the target style makes of them is put in, and the rest (blinks, the
take's own variation) is moment-matched.
It needs only what the method already has (V, trained on audio-derived visemes, and the style
labels): no paired takes.

Offers :func:`reader_input_map` (how V reads G's normalised controls), :func:`smooth_probs` and
:func:`context_features` (the smoothed probabilities of the frames around each frame, the map's
input) and :func:`fit_viseme_path`.
Raises :class:`~facts.toolkit.errors.FactsError` when V's rig, frame rate or controls do not fit.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import torch

# Ridge of the per-combination fit (normalised units, summed over frames): it only steadies
# features V never fires for in a style; thousands of frames per style outweigh it.
RIDGE = 1.0


# A 5-frame Hann window: V's probabilities flicker from frame to frame where two visemes are
# close, and a map of raw probabilities passes the flicker on (measured: jitter ratio 1.11 against
# 1.01 smoothed, paired error unchanged); at 60 Hz it keeps every viseme of two frames or more.
SMOOTHING = (0.25, 0.75, 1.0, 0.75, 0.25)


def smooth_probs(probs: torch.Tensor) -> torch.Tensor:
    """``probs [B, T, V]`` low-passed over time with :data:`SMOOTHING` (the ends repeated)."""
    half, t = len(SMOOTHING) // 2, probs.shape[1]
    padded = torch.cat([probs[:, :1].expand(-1, half, -1), probs, probs[:, -1:].expand(-1, half, -1)], dim=1)
    total = sum(SMOOTHING)
    return sum((w / total) * padded[:, k : k + t] for k, w in enumerate(SMOOTHING))


def context_features(probs: torch.Tensor, context: int) -> torch.Tensor:
    """``probs [B, T, V]`` -> ``[B, T, V * (2 context + 1)]``: each frame's probabilities and those
    ``context`` frames before and after (the first and last frame repeated past the ends)."""
    if context == 0:
        return probs
    t = probs.shape[1]
    padded = torch.cat([probs[:, :1].expand(-1, context, -1), probs, probs[:, -1:].expand(-1, context, -1)], dim=1)
    return torch.cat([padded[:, k : k + t] for k in range(2 * context + 1)], dim=-1)


def reader_input_map(ckpt: Any, store: Any) -> tuple[list[int], list[float], list[float]]:
    """``(index, scale, shift)`` with which V reads ``store``'s normalised controls ``x``:
    ``V(x[..., index] * scale + shift)`` (V's controls picked by name, V's normalisation), as
    plain lists for G's spec."""
    from .foreign_classifier import input_map  # here: foreign_classifier -> checkpoint -> networks -> us

    mapping = input_map(ckpt, store)
    if mapping is None:
        n = len(store.control_names)
        return list(range(n)), [1.0] * n, [0.0] * n
    index, scale, shift = mapping
    return index.tolist(), scale.tolist(), shift.tolist()


def fit_viseme_path(store: Any, generator: Any, var_floor: float = 1e-6
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The viseme path's start from ``store``'s training split, for ``generator`` (which holds V).

    Returns ``(intercepts [K, N], maps [K, F, N], log_sds [K, N], present [K])`` per combination
    of labels (in :func:`~facts.train.networks.combination_code` order), in normalised units:
    the ridge fit of the combination's frames on ``[context_features(p), 1]`` for the path's
    columns (other columns: map 0, intercept the mean), and the log spread of what it leaves
    (variances floored at ``var_floor``, as ``combination_statistics`` does). ``present`` is
    False for a combination without training frames (all zeros here: the caller falls back).
    """
    takes = store.takes
    mean, std = np.asarray(store.mean, np.float64), np.asarray(store.std, np.float64)
    sizes = [len(labels) for _, labels in store.style_axes]
    columns = generator.viseme_columns.nonzero().flatten().tolist()
    n, feats = len(store.control_names), generator.viseme_map.in_features
    device = generator.viseme_map.weight.device
    sums: dict[tuple[int, ...], list] = {}
    for r in takes.in_split("train"):
        key = tuple(int(v) for v in takes.styles[r])
        lo, length = int(takes.offset[r]), int(takes.length[r])
        z = (np.asarray(store.frames[lo : lo + length], np.float64) - mean) / std
        with torch.no_grad():
            x = torch.as_tensor(z, dtype=torch.float32, device=device)[None]
            f = generator.viseme_features(x)[0].double().cpu().numpy()
        f = np.concatenate([f, np.ones((length, 1))], axis=1)
        acc = sums.setdefault(key, [np.zeros((feats + 1, feats + 1)), np.zeros((feats + 1, n)), np.zeros(n),
                                    np.zeros(n), 0])
        acc[0] += f.T @ f
        acc[1] += f.T @ z
        acc[2] += z.sum(0)
        acc[3] += (z * z).sum(0)
        acc[4] += length
    n_combos = int(np.prod(sizes))
    intercepts, maps, log_sds = np.zeros((n_combos, n)), np.zeros((n_combos, feats, n)), np.zeros((n_combos, n))
    missing = []
    for k, key in enumerate(itertools.product(*(range(s) for s in sizes))):
        if key not in sums or sums[key][4] == 0:
            missing.append(k)
            continue
        ff, fz, s1, s2, count = sums[key]
        ridge = RIDGE * np.eye(feats + 1)
        ridge[-1, -1] = 0.0  # the intercept is not shrunk
        w = np.linalg.solve(ff + ridge, fz)
        m = s1 / count
        var = s2 / count - m * m  # the plain moments, for the columns the map does not reach
        intercepts[k] = m
        w_c = w[:, columns]
        maps[k][:, columns] = w_c[:-1]
        intercepts[k, columns] = w_c[-1]
        # Residual second moment from the sums: E[(z - f w)^2] = (z'z - 2 w'f'z + w'f'f w) / count.
        res = (s2[columns] - 2 * np.einsum("fc,fc->c", w_c, fz[:, columns])
               + np.einsum("fc,fg,gc->c", w_c, ff, w_c)) / count
        res_mean = (s1[columns] - ff[-1] @ w_c) / count  # ff's last row is the frames' feature sum
        var[columns] = res - res_mean * res_mean
        log_sds[k] = 0.5 * np.log(np.maximum(var, var_floor))
    present = torch.ones(n_combos, dtype=torch.bool)
    present[missing] = False
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    return as_t(intercepts), as_t(maps), as_t(log_sds), present
