"""Loading windows for training: a device-resident sampler and a map-style torch Dataset.

:class:`DeviceWindowSampler` is the fast path. It puts the whole store on the training
device once (normalised frames, viseme targets and a per-frame ``has_visemes`` flag; 30
minutes of ARKit at 60 fps is ~30 MB) and builds every batch by index on the device: the
batch's window starts plus ``arange(T)`` give ``B * T`` frame rows, gathered with one
``index_select`` per array, with no Python loop per window, so data loading never limits
training. Window order comes from a
``torch.Generator`` on the CPU (identical on every device): a fresh random permutation of
the split's windows per epoch, consumed batch by batch. :meth:`~DeviceWindowSampler.state_dict`
captures the generator and the position, so a resumed run sees exactly the same batches.

:class:`WindowDataset` serves the same windows one at a time from the memory-mapped store
for a ``torch.utils.data.DataLoader``; item ``i`` is window ``i`` of the sampler.

Both return :class:`WindowBatch` (a ``NamedTuple``, which the DataLoader's default collate
stacks field by field). A ``window`` T other than the build's recomputes the valid starts
(takes shorter than T give no windows). Raises :class:`FactsError` for an empty split or a
state from a different dataset; :class:`FormatError` naming the dataset's ``meta.json`` and the
control when its normalisation statistics make a control's values non-finite (a std of 0).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np
import torch

from facts.toolkit.errors import FactsError, FormatError

from .store import META, DatasetStore


class WindowBatch(NamedTuple):
    """A batch (or, from :class:`WindowDataset`, one item without the batch axis)."""

    controls: torch.Tensor  # float32 [B, T, N], normalised
    styles: torch.Tensor  # int64 [B, A], label index per axis
    visemes: torch.Tensor  # float32 [B, T, 16]
    has_visemes: torch.Tensor  # bool [B]


def _split_windows(
    store: DatasetStore, split: str, window: int | None
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    T = store.window if window is None else int(window)
    starts = np.array(store.window_starts(split, T), np.int64)  # a writable copy of the mapped index
    if len(starts) == 0:
        raise FactsError(
            f"{store.path}: the {split} split has no {T}-frame windows "
            f"({store.splits.get(split, {}).get('takes', 0)} takes, shortest {store.shortest_take(split)} frames)"
        )
    takes = store.window_takes(split, T)
    return T, starts, store.takes.styles[takes], store.takes.has_visemes[takes]


def check_normalised(store: DatasetStore, finite: np.ndarray) -> None:
    """Refuse ``store`` when normalising a control gives non-finite values (``finite``: bool
    ``[N]``, whether each control's normalised frames all are), naming the first such control
    and its statistics: a zero or vanishing std, or a mean or std float32 cannot hold, would
    otherwise reach training as a NaN loss."""
    bad = np.flatnonzero(~np.asarray(finite, bool))
    if not len(bad):
        return
    i = int(bad[0])
    more = f" (and {len(bad) - 1} other controls)" if len(bad) > 1 else ""
    raise FormatError(store.path / META, f"the normalisation of control {store.control_names[i]!r}{more} "
                      f"(mean {float(store.mean[i]):.6g}, std {float(store.std[i]):.6g}) makes its values non-finite; "
                      "std must be above 0 (facts build-dataset keeps it at 0.001 or more): rebuild the dataset")


class DeviceWindowSampler:
    """Random batches of ``split``'s windows, gathered on ``device``; see the module doc."""

    def __init__(
        self,
        store: DatasetStore,
        split: str,
        batch_size: int,
        device: str | torch.device,
        seed: int,
        window: int | None = None,
    ) -> None:
        if batch_size < 1:
            raise FactsError(f"batch size must be at least 1, got {batch_size}")
        self.store = store
        self.split = split
        self.batch_size = int(batch_size)
        self.device = torch.device(device)
        self.seed = int(seed)
        self.window, starts, styles, _ = _split_windows(store, split, window)
        self.n_windows = len(starts)
        mean = torch.from_numpy(store.mean).to(self.device)
        std = torch.from_numpy(store.std).to(self.device)
        self._frames = torch.tensor(np.asarray(store.frames), device=self.device).sub_(mean).div_(std)
        check_normalised(store, torch.isfinite(self._frames).all(dim=0).cpu().numpy())
        self._visemes = torch.tensor(np.asarray(store.visemes), device=self.device)
        self._has = torch.from_numpy(store.takes.frame_has_visemes()).to(self.device)
        self._starts = torch.from_numpy(starts).to(self.device)
        self._styles = torch.from_numpy(styles).to(self.device)
        self._steps = torch.arange(self.window, device=self.device)
        self._gen = torch.Generator(device="cpu")
        self._gen.manual_seed(self.seed)
        self._epoch_rng = self._gen.get_state()
        self._perm: torch.Tensor | None = None
        self._pos = 0
        self.epoch = 0  # permutations started so far

    def _new_epoch(self) -> None:
        self._epoch_rng = self._gen.get_state()
        self._perm = torch.randperm(self.n_windows, generator=self._gen)
        self._pos = 0
        self.epoch += 1

    def next_indices(self) -> torch.Tensor:
        """The next batch's window indices (CPU int64 ``[batch_size]``); advances the order."""
        parts = []
        need = self.batch_size
        while need:
            if self._perm is None or self._pos == self.n_windows:
                self._new_epoch()
            assert self._perm is not None
            n = min(need, self.n_windows - self._pos)
            parts.append(self._perm[self._pos : self._pos + n])
            self._pos += n
            need -= n
        return torch.cat(parts)

    def batch(self, indices: torch.Tensor) -> WindowBatch:
        """Gather the windows with these indices (into the split's window list) on the device."""
        idx = torch.as_tensor(indices, dtype=torch.int64).to(self.device)
        starts = self._starts[idx]
        # One flat row gather per array (index_select is the fastest gather on CPU and GPU).
        rows = (starts[:, None] + self._steps[None, :]).reshape(-1)
        shape = (len(idx), self.window, -1)
        return WindowBatch(
            controls=self._frames.index_select(0, rows).view(shape),
            styles=self._styles[idx],
            visemes=self._visemes.index_select(0, rows).view(shape),
            has_visemes=self._has[starts],
        )

    def sample(self) -> WindowBatch:
        """The next training batch."""
        return self.batch(self.next_indices())

    def iterate_all(self, batch_size: int | None = None) -> Iterator[WindowBatch]:
        """Every window once, in index order (validation); the last batch may be smaller."""
        bs = self.batch_size if batch_size is None else int(batch_size)
        for i in range(0, self.n_windows, bs):
            yield self.batch(torch.arange(i, min(i + bs, self.n_windows)))

    def state_dict(self) -> dict[str, Any]:
        """The sampling state: generator at the current epoch's start, epoch and position."""
        return {
            "fingerprint": self.store.fingerprint,
            "split": self.split,
            "window": self.window,
            "n_windows": self.n_windows,
            "seed": self.seed,
            "epoch": self.epoch,
            "position": self._pos,
            "epoch_rng": self._epoch_rng.clone(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Resume the order saved by :meth:`state_dict` (same dataset, split and window)."""
        mine = self.state_dict()
        for key in ("fingerprint", "split", "window", "n_windows"):
            if state.get(key) != mine[key]:
                raise FactsError(
                    f"the sampler state is for a different {key} ({state.get(key)!r}, this one is {mine[key]!r})"
                )
        self.seed = int(state["seed"])
        self._gen.set_state(state["epoch_rng"].clone())
        self.epoch = int(state["epoch"])
        self._epoch_rng = state["epoch_rng"].clone()
        self._perm = torch.randperm(self.n_windows, generator=self._gen) if self.epoch > 0 else None
        self._pos = int(state["position"])


class WindowDataset(torch.utils.data.Dataset):
    """``split``'s windows from the memory-mapped store, one :class:`WindowBatch` item each."""

    def __init__(self, store: DatasetStore, split: str, window: int | None = None) -> None:
        self.store = store
        self.split = split
        self.window, self._starts, self._styles, self._has = _split_windows(store, split, window)
        self._mean = torch.from_numpy(store.mean)
        self._std = torch.from_numpy(store.std)

    def __len__(self) -> int:
        return len(self._starts)

    def __getitem__(self, i: int) -> WindowBatch:
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        s = int(self._starts[i])
        rows = slice(s, s + self.window)
        controls = torch.tensor(np.asarray(self.store.frames[rows])).sub_(self._mean).div_(self._std)
        return WindowBatch(
            controls=controls,
            styles=torch.from_numpy(self._styles[i].copy()),
            visemes=torch.tensor(np.asarray(self.store.visemes[rows])),
            has_visemes=torch.tensor(bool(self._has[i])),
        )
