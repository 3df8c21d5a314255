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

With ``net.viseme_map_hidden = H`` the map is :class:`VisemeMap`: the same linear map plus an
MLP correction (two GELU layers of width ``H`` shared by the combinations, a linear head per
combination) fitted with an L1 loss and dropout to what the linear map leaves, and kept only
as far as it lowers the error on held-out training takes (early stopping; a dataset too small
to show a gain keeps the linear map). A style's mouth is not linear in its visemes; on the
synthetic corpus an MLP of V's visemes predicts a style's own held-out mouth frames with an
error of 0.0097 against the linear map's 0.0149.

With ``net.viseme_causal`` (and a causal V, ``net.viseme_lookahead = 0``) the smoothing window
and the context end at each frame instead of being centred on it, so G's output at a frame reads
no later frame and G streams: its state then carries V's GRU state and the last
:func:`history_frames` probabilities besides its own GRU state (:func:`causal_features_from`).

Offers :func:`smooth_probs` and :func:`context_features` (the smoothed probabilities of the
frames around each frame, the map's input), :func:`history_frames` and
:func:`causal_features_from` (the causal features chunk by chunk), :class:`VisemeMap` and
:func:`fit_viseme_path`; how V reads G's normalised controls is
:func:`facts.train.foreign_classifier.reader_input_map`. Raises nothing of its own.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

# Ridge of the per-combination fit (normalised units, summed over frames): it only steadies
# features V never fires for in a style; thousands of frames per style outweigh it.
RIDGE = 1.0

# The MLP map's fit (normalised units): Adam steps over frames drawn per combination. L1 and
# dropout, measured on the synthetic corpus (seed 0, paired mouth error of the path, an MLP of
# the whole target): L1 with dropout 0.1 0.0079, without dropout 0.0083, mean squared error
# 0.0090 (linear: 0.0087).
MAP_STEPS = 4000
MAP_CHECK_EVERY = 250  # steps between held-out checks (early stopping)
MAP_HOLD_OUT = 5  # a combination's last training take and every 5th before it check the fit (one take: none)
MAP_BATCH = 128  # frames per combination and step
MAP_LR = 1e-3
MAP_WEIGHT_DECAY = 1e-4
MAP_DROPOUT = 0.1


class VisemeMap(nn.Module):
    """``features [..., F] -> [..., K * N]``: a linear map (the ridge fit) plus a correction, two
    GELU layers shared by the ``K`` combinations and a linear head per combination (``N``
    controls each, combination-major like the linear map). The head starts at zero, so the map
    starts as the linear one."""

    def __init__(self, features: int, hidden: int, outputs: int) -> None:
        super().__init__()
        self.linear = nn.Linear(features, outputs, bias=False)
        self.hidden1 = nn.Linear(features, hidden)
        self.hidden2 = nn.Linear(hidden, hidden)
        self.head = nn.Linear(hidden, outputs, bias=False)
        nn.init.zeros_(self.linear.weight)
        nn.init.zeros_(self.head.weight)

    def correction(self, f: torch.Tensor, dropout: float = 0.0) -> torch.Tensor:
        """The MLP's part; ``dropout`` (only while :func:`fit_viseme_path` fits it) after each hidden layer."""
        h = F.dropout(F.gelu(self.hidden1(f)), dropout, dropout > 0)
        h = F.dropout(F.gelu(self.hidden2(h)), dropout, dropout > 0)
        return self.head(h)

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        return self.linear(f) + self.correction(f)


# A 5-frame Hann window: V's probabilities flicker from frame to frame where two visemes are
# close, and a map of raw probabilities passes the flicker on (measured: jitter ratio 1.11 against
# 1.01 smoothed, paired error unchanged); at 60 Hz it keeps every viseme of two frames or more.
SMOOTHING = (0.25, 0.75, 1.0, 0.75, 0.25)


def _padded(x: torch.Tensor, before: int, after: int) -> torch.Tensor:
    """``x [B, T, V]`` with its first frame repeated ``before`` times and its last ``after`` times."""
    return torch.cat([x[:, :1].expand(-1, before, -1), x, x[:, -1:].expand(-1, after, -1)], dim=1)


def _smoothed_valid(padded: torch.Tensor, t: int) -> torch.Tensor:
    """The :data:`SMOOTHING` window over ``padded [B, t + 4, V]``, one value per window: ``[B, t, V]``."""
    total = sum(SMOOTHING)
    return sum((w / total) * padded[:, k : k + t] for k, w in enumerate(SMOOTHING))


def _context_valid(padded: torch.Tensor, context: int, t: int) -> torch.Tensor:
    """Frames ``k .. k + t`` of ``padded [B, t + 2 context, V]`` side by side for each ``k``:
    ``[B, t, V * (2 context + 1)]``."""
    if context == 0:
        return padded
    return torch.cat([padded[:, k : k + t] for k in range(2 * context + 1)], dim=-1)


def smooth_probs(probs: torch.Tensor) -> torch.Tensor:
    """``probs [B, T, V]`` low-passed over time with :data:`SMOOTHING` (the ends repeated)."""
    half = len(SMOOTHING) // 2
    return _smoothed_valid(_padded(probs, half, half), probs.shape[1])


def context_features(probs: torch.Tensor, context: int) -> torch.Tensor:
    """``probs [B, T, V]`` -> ``[B, T, V * (2 context + 1)]``: each frame's probabilities and those
    ``context`` frames before and after (the first and last frame repeated past the ends)."""
    return _context_valid(_padded(probs, context, context), context, probs.shape[1])


def history_frames(context: int) -> int:
    """Past frames of V's probabilities the causal features of a frame read: the smoothing's
    and the context's."""
    return len(SMOOTHING) - 1 + 2 * context


def causal_features_from(probs: torch.Tensor, history: torch.Tensor | None, context: int) -> tuple[torch.Tensor,
                                                                                                    torch.Tensor]:
    """The causal map features of ``probs [B, T, V]`` (new frames) after ``history [B, P, V]``, the
    :func:`history_frames` probabilities before them (``None`` at the start of a take: its first
    frame repeated). A frame's features are the :data:`SMOOTHING` window ending at it, and that
    smoothed value at it and the ``2 context`` frames before it. Returns ``(features [B, T, F],
    the history to pass with the next frames)``; over chunks it gives what one pass gives."""
    p, t = history_frames(context), probs.shape[1]
    past = probs[:, :1].expand(-1, p, -1) if history is None else history
    joined = torch.cat([past, probs], dim=1)
    smoothed = _smoothed_valid(joined, t + 2 * context)
    return _context_valid(smoothed, context, t), joined[:, joined.shape[1] - p :]


def _frames_by_combination(store: Any, generator: Any) -> dict[tuple[int, ...], list[tuple[np.ndarray, np.ndarray]]]:
    """Per combination of labels, per training take: its map features ``[frames, F]`` and
    normalised controls ``[frames, N]`` (float64)."""
    takes = store.takes
    mean, std = np.asarray(store.mean, np.float64), np.asarray(store.std, np.float64)
    device = next(generator.reader.parameters()).device
    parts: dict[tuple[int, ...], list] = {}
    for r in takes.in_split("train"):
        key = tuple(int(v) for v in takes.styles[r])
        lo, length = int(takes.offset[r]), int(takes.length[r])
        z = (np.asarray(store.frames[lo : lo + length], np.float64) - mean) / std
        with torch.no_grad():
            x = torch.as_tensor(z, dtype=torch.float32, device=device)[None]
            f = generator.viseme_features(x)[0].double().cpu().numpy()
        parts.setdefault(key, []).append((f, z))
    return parts


def _stack(takes: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    return np.concatenate([f for f, _ in takes]), np.concatenate([z for _, z in takes])


def _ridge_maps(data: dict, keys: list, columns: list[int], n: int, feats: int) -> tuple[np.ndarray, np.ndarray]:
    """Per combination the ridge fit on ``[features, 1]``: ``(maps [K, F, N], intercepts [K, N])``
    for ``columns`` (the other controls: 0)."""
    maps, intercepts = np.zeros((len(keys), feats, n)), np.zeros((len(keys), n))
    for k, key in enumerate(keys):
        if key not in data:
            continue
        f, z = _stack(data[key])
        f = np.concatenate([f, np.ones((len(f), 1))], axis=1)
        ridge = RIDGE * np.eye(feats + 1)
        ridge[-1, -1] = 0.0  # the intercept is not shrunk
        w = np.linalg.solve(f.T @ f + ridge, f.T @ z[:, columns])
        maps[k][:, columns] = w[:-1]
        intercepts[k, columns] = w[-1]
    return maps, intercepts


def _fit_correction(vmap: VisemeMap, data: dict, keys: list, columns: list[int], n: int,
                    intercepts: np.ndarray, seed: int) -> tuple[int, float, float]:
    """Fit ``vmap``'s MLP correction (in place) to what its linear map leaves, with L1 on ``columns``.

    A combination's last training take and every :data:`MAP_HOLD_OUT`-th before it are held out
    (none of a combination with one take). The correction kept is the one of the check (every
    :data:`MAP_CHECK_EVERY` steps, step 0 included: no correction) with the lowest held-out
    error, so it never does worse there than the linear map. Returns ``(steps kept, held-out L1
    of the linear map, of the map kept)``; without held-out takes the correction stays zero and
    both errors are NaN."""
    device = vmap.head.weight.device
    cols = torch.as_tensor(columns, dtype=torch.long, device=device)
    k_of = {key: k for k, key in enumerate(keys)}

    def tensors(chosen: list[tuple[int, tuple[np.ndarray, np.ndarray]]]) -> list[tuple[int, torch.Tensor,
                                                                                      torch.Tensor]]:
        out = []
        for k, (f, z) in chosen:
            ft = torch.as_tensor(f, dtype=torch.float32, device=device)
            with torch.no_grad():  # the target: what the linear map and the intercept leave
                lin = vmap.linear(ft).unflatten(-1, (len(keys), n))[:, k].index_select(-1, cols)
            zt = torch.as_tensor(z[:, columns] - intercepts[k, columns], dtype=torch.float32, device=device)
            out.append((k, ft, zt - lin))
        return out

    fit, held = [], []
    for key, takes in data.items():
        for i, take in enumerate(takes):
            # the last take and every MAP_HOLD_OUT-th before it, so that 2 takes already check the fit
            checks = len(takes) > 1 and (len(takes) - 1 - i) % MAP_HOLD_OUT == 0
            (held if checks else fit).append((k_of[key], take))
    by_combo: dict[int, list] = {}
    for k, take in fit:
        by_combo.setdefault(k, []).append(take)
    train = tensors([(k, _stack(takes)) for k, takes in sorted(by_combo.items())])
    check = tensors(held)
    if not check:
        return 0, float("nan"), float("nan")

    def held_out_error() -> float:
        with torch.no_grad():
            total = sum(float((vmap.correction(f).unflatten(-1, (len(keys), n))[:, k].index_select(-1, cols) - r)
                              .abs().sum()) for k, f, r in check)
        return total / sum(r.numel() for _, _, r in check)

    frozen = [p for p in vmap.parameters() if not p.requires_grad]  # a frozen path may be refitted
    for p in frozen:
        p.requires_grad_(True)
    params = [*vmap.hidden1.parameters(), *vmap.hidden2.parameters(), *vmap.head.parameters()]
    opt = torch.optim.AdamW(params, lr=MAP_LR, weight_decay=MAP_WEIGHT_DECAY)
    rng = np.random.default_rng([seed, 7])
    linear_error = best_error = held_out_error()
    best_step, best_state = 0, {name: v.clone() for name, v in vmap.state_dict().items()}
    with torch.random.fork_rng(devices=[]), torch.enable_grad():
        torch.manual_seed(seed)
        for step in range(1, MAP_STEPS + 1):
            picks = [torch.as_tensor(rng.integers(0, len(f), MAP_BATCH), device=device) for _, f, _ in train]
            out = vmap.correction(torch.cat([f[i] for (_, f, _), i in zip(train, picks)]), MAP_DROPOUT)
            out = out.unflatten(-1, (len(keys), n))
            loss = sum(F.l1_loss(out[j * MAP_BATCH : (j + 1) * MAP_BATCH, k].index_select(-1, cols), r[i])
                       for j, ((k, _, r), i) in enumerate(zip(train, picks)))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if step % MAP_CHECK_EVERY == 0:
                error = held_out_error()
                if error < best_error:
                    best_error, best_step = error, step
                    best_state = {name: v.clone() for name, v in vmap.state_dict().items()}
    vmap.load_state_dict(best_state)
    for p in frozen:
        p.requires_grad_(False)
    return best_step, linear_error, best_error


def fit_viseme_path(store: Any, generator: Any, var_floor: float = 1e-6, seed: int = 0,
                    say: Callable[[str], None] | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Fit ``generator``'s viseme map (in place) to ``store``'s training split; return the path's start.

    The linear map is each combination's ridge fit of its frames on ``[context_features(p), 1]``
    for the path's columns; a :class:`VisemeMap` holds that fit and adds its MLP correction
    (:func:`_fit_correction`; ``seed`` draws its frames and dropout, the global random state is
    left as it was; ``say`` gets one line on what the correction gained). Returns
    ``(intercepts [K, N], log_sds [K, N], present [K])`` per combination of labels (in
    :func:`~facts.train.networks.combination_code` order), in normalised units: for the path's
    columns the mean and log spread of what the map leaves (variances floored at ``var_floor``,
    as ``combination_statistics`` does), for the other columns the plain moments. ``present``
    is False for a combination without training frames (zeros here: the caller falls back).
    """
    sizes = [len(labels) for _, labels in store.style_axes]
    keys = list(itertools.product(*(range(s) for s in sizes)))
    columns = generator.viseme_columns.nonzero().flatten().tolist()
    n = len(store.control_names)
    data = _frames_by_combination(store, generator)
    vmap = generator.viseme_map
    linear = vmap.linear if isinstance(vmap, VisemeMap) else vmap
    maps, intercepts = _ridge_maps(data, keys, columns, n, linear.in_features)
    with torch.no_grad():
        # [K, F, N] -> the map's [K * N, F] weight (its output is combination-major).
        linear.weight.copy_(torch.as_tensor(maps, dtype=torch.float32).permute(0, 2, 1).reshape(-1, maps.shape[1]))
    if isinstance(vmap, VisemeMap):
        steps, before, after = _fit_correction(vmap, data, keys, columns, n, intercepts, seed)
        if steps:
            line = (f"net.viseme_map_hidden: the MLP correction kept after {steps} of {MAP_STEPS} steps "
                    f"(held-out L1 of the mouth {before:.4f} -> {after:.4f}, normalised)")
        elif np.isnan(before):
            line = ("net.viseme_map_hidden: no MLP correction (no style has 2 training takes to hold one out "
                    "and check it on): the map is linear")
        else:
            line = (f"net.viseme_map_hidden: no MLP correction kept (none lowered the held-out error, "
                    f"{before:.4f}): the map is linear")
        if say is not None:
            say(line)
    log_sds = np.zeros((len(keys), n))
    present = torch.zeros(len(keys), dtype=torch.bool)
    device = linear.weight.device
    for k, key in enumerate(keys):
        if key not in data:
            continue
        present[k] = True
        f, z = _stack(data[key])
        with torch.no_grad():
            mapped = vmap(torch.as_tensor(f, dtype=torch.float32, device=device))
        left = z.copy()
        left[:, columns] -= mapped.unflatten(-1, (len(keys), n))[:, k].double().cpu().numpy()[:, columns]
        # the intercept is the mean of what the map leaves (for the ridge, its own intercept)
        intercepts[k] = left.mean(0)
        log_sds[k] = 0.5 * np.log(np.maximum(left.var(0), var_floor))
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    return as_t(intercepts), as_t(log_sds), present
