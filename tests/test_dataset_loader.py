"""Loaders: the device sampler and the DataLoader path give the same windows; resuming is exact."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from test_dataset_corpus import standard_takes, write_corpus

from facts.datasets.build import BuildOptions, build_dataset
from facts.datasets.loader import DeviceWindowSampler, WindowBatch, WindowDataset
from facts.datasets.store import DatasetStore, open_dataset
from facts.toolkit.errors import FactsError


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> DatasetStore:
    root = tmp_path_factory.mktemp("loader")
    takes = standard_takes(2, frames=40)
    takes[1]["aligned"] = False
    manifest = write_corpus(root / "corpus", takes)
    return open_dataset(build_dataset(manifest, root / "ds", BuildOptions(rig="arkit", val=0.25, stride=2)).path)


def test_batch_fields(store: DatasetStore) -> None:
    s = DeviceWindowSampler(store, "train", 8, "cpu", seed=0)
    b = s.sample()
    n = len(store.control_names)
    assert b.controls.shape == (8, 30, n) and b.controls.dtype == torch.float32
    assert b.styles.shape == (8, 2) and b.styles.dtype == torch.int64
    assert b.visemes.shape == (8, 30, 16) and b.has_visemes.shape == (8,) and b.has_visemes.dtype == torch.bool


def test_windows_are_the_normalised_store_frames(store: DatasetStore) -> None:
    s = DeviceWindowSampler(store, "train", 4, "cpu", seed=1)
    idx = s.next_indices()
    b = s.batch(idx)
    starts = store.window_starts("train")
    takes = store.window_takes("train")
    for j, i in enumerate(idx.tolist()):
        raw = np.asarray(store.frames[starts[i] : starts[i] + 30])
        np.testing.assert_allclose(b.controls[j].numpy(), (raw - store.mean) / store.std, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(b.styles[j].numpy(), store.takes.styles[takes[i]])
        assert bool(b.has_visemes[j]) == bool(store.takes.has_visemes[takes[i]])
        np.testing.assert_array_equal(b.visemes[j].numpy(), store.visemes[starts[i] : starts[i] + 30])


def test_sampler_and_dataloader_agree(store: DatasetStore) -> None:
    order = DeviceWindowSampler(store, "train", 5, "cpu", seed=3)
    batches = [order.next_indices().tolist() for _ in range(4)]
    sampler = DeviceWindowSampler(store, "train", 5, "cpu", seed=3)
    loader = torch.utils.data.DataLoader(WindowDataset(store, "train"), batch_sampler=batches)
    for from_loader in loader:
        from_sampler = sampler.sample()
        assert isinstance(from_loader, WindowBatch)
        for a, b in zip(from_sampler, from_loader):
            assert torch.equal(a, b)


def test_every_window_once_per_epoch_and_exact_resume(store: DatasetStore) -> None:
    s = DeviceWindowSampler(store, "train", 7, "cpu", seed=5)
    w = s.n_windows
    seen = torch.cat([s.next_indices() for _ in range(w // 7)])
    assert len(set(seen.tolist())) == len(seen)  # no repeats inside the first epoch
    saved = io.BytesIO()
    torch.save(s.state_dict(), saved)  # as a trainer's resume state does
    ahead = [s.next_indices() for _ in range(w)]  # crosses epoch boundaries
    fresh = DeviceWindowSampler(store, "train", 7, "cpu", seed=99)
    saved.seek(0)
    fresh.load_state_dict(torch.load(saved, weights_only=True))
    for expect in ahead:
        assert torch.equal(fresh.next_indices(), expect)
    assert DeviceWindowSampler(store, "train", 7, "cpu", seed=6).next_indices().tolist() != seen[:7].tolist()


def test_state_from_another_split_is_refused(store: DatasetStore) -> None:
    state = DeviceWindowSampler(store, "val", 2, "cpu", seed=0).state_dict()
    with pytest.raises(FactsError, match="different split"):
        DeviceWindowSampler(store, "train", 2, "cpu", seed=0).load_state_dict(state)


def test_iterate_all_covers_the_split_in_order(store: DatasetStore) -> None:
    s = DeviceWindowSampler(store, "val", 4, "cpu", seed=0)
    batches = list(s.iterate_all(3))
    assert sum(len(b.controls) for b in batches) == s.n_windows == len(store.window_starts("val"))
    first = WindowDataset(store, "val")[0]
    assert torch.equal(batches[0].controls[0], first.controls)


def test_other_window_length(store: DatasetStore) -> None:
    s = DeviceWindowSampler(store, "train", 3, "cpu", seed=0, window=12)
    assert s.sample().controls.shape[1] == 12
    assert s.n_windows == len(store.window_starts("train", 12)) > len(store.window_starts("train"))
    assert len(WindowDataset(store, "train", window=12)) == s.n_windows
    with pytest.raises(FactsError, match="no 500-frame windows"):
        DeviceWindowSampler(store, "train", 3, "cpu", seed=0, window=500)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_sampler_matches_cpu(store: DatasetStore) -> None:
    cpu = DeviceWindowSampler(store, "train", 16, "cpu", seed=4)
    gpu = DeviceWindowSampler(store, "train", 16, "cuda", seed=4)
    for _ in range(3):
        a, b = cpu.sample(), gpu.sample()
        assert b.controls.device.type == "cuda"
        for x, y in zip(a, b):
            assert torch.equal(x, y.cpu())
