"""Seeds and random-number-generator state: everything a resumed run needs to continue exactly.

:func:`seed_everything` seeds Python's ``random``, NumPy's global generator and torch (CPU and
every CUDA device), offset by the process rank so data-parallel workers differ.
:func:`capture_rng` / :func:`restore_rng` save and restore all of them as tensors and plain
numbers (loadable with ``torch.load(weights_only=True)``). :func:`stream_seed` gives each private
generator of a run (one per purpose, per rank) its own seed, and :data:`VALIDATION_STREAM` is the
stream validation draws from, apart from training's.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch

#: Multipliers that keep (seed, stream, rank) triples from colliding: primes, so nearby seeds
#: and streams map to distant values.
SEED_STRIDE = 1000003
STREAM_STRIDE = 7919
#: The stream of the fixed targets and dropout masks validation uses, far from any training stream.
VALIDATION_STREAM = 424242


def stream_seed(seed: int, stream: int, rank: int = 0) -> int:
    """The seed of private generator ``stream`` of a run seeded ``seed``, on process ``rank``."""
    return int(seed) * SEED_STRIDE + int(stream) * STREAM_STRIDE + int(rank)


def seed_everything(seed: int, rank: int = 0) -> int:
    """Seed ``random``, NumPy and torch with ``seed + rank``; return that seed."""
    s = int(seed) + int(rank)
    random.seed(s)
    np.random.seed(s % (2**32))
    torch.manual_seed(s)
    return s


def capture_rng() -> dict[str, Any]:
    """The state of every global generator, as tensors, ints and tuples."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": {"kind": str(kind), "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
                  "pos": int(pos), "has_gauss": int(has_gauss), "cached": float(cached)},
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: dict[str, Any]) -> None:
    """Restore what :func:`capture_rng` returned."""
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])

