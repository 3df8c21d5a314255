"""Data-parallel training on several processes (the torchrun path), on the CPU with gloo.

The test starts the ranks itself, as ``torchrun`` would (``RANK``, ``WORLD_SIZE``,
``MASTER_ADDR``/``MASTER_PORT`` in each process's environment; no torchrun binary), and runs
``facts train stargan`` in each: the StarGAN, whose critic's gradient penalty is a double
backward pass and the reason the trainer averages gradients itself instead of using DDP.

Two processes of ``batch_size`` B each must equal one process training on their 2B windows.
:class:`TwoRanksInOne` makes a single-process trainer draw exactly that global batch: the
windows, target styles and penalty interpolation weights of rank 0 and of rank 1 (each from
that rank's own seeded stream), concatenated. Dropout is off (its masks come from each rank's
global generator). The two agree to float rounding (the all-reduce sums in another order);
the measured difference is printed (``pytest -s``).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from test_train_trainer import CPU, TINY, single_thread, write_synthetic_store

from facts.datasets.loader import DeviceWindowSampler, WindowBatch
from facts.datasets.store import open_dataset
from facts.train import train_stargan
from facts.train.checkpoint import load_checkpoint
from facts.train.config import load_config
from facts.train.run_dir import RunDir, load_state
from facts.train.seeding import stream_seed
from facts.train.train_stargan import StarGANTrainer
from facts.train.train_viseme import VisemeTrainer

B = 8
STEPS = 4
# No dropout (its masks are drawn per rank), a G step every other step, EMA on: every part of
# the state a data-parallel step changes. Weight decay makes the update depend on the gradient's
# scale (Adam's alone hardly does), so a sum of the ranks' gradients instead of their mean shows.
SETTINGS = TINY + [f"batch_size={B}", "net.dropout=0", "gan.n_critic=2", "gan.ema_decay=0.9", "val.every=0",
                   "log.every=1", "ckpt.every=2", "threads=1", "device=cpu", "optim.lr=1e-3", "optim.weight_decay=0.1"]
# Float rounding of sums taken in another order, over a few Adam steps; a wrong average (a sum,
# or one rank's gradient) is off by about the learning rate, 1e-3 per step.
TOLERANCE = 1e-5


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_ranks(argvs: list[list[str]]) -> list[subprocess.Popen]:
    """``facts ARGV`` for each of ``argvs`` (rank 0 first), each process with the environment
    torchrun gives its workers."""
    port, world = free_port(), len(argvs)
    procs = []
    for rank, argv in enumerate(argvs):
        env = {**os.environ, "RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": str(world),
               "LOCAL_WORLD_SIZE": str(world), "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port),
               "FACTS_NO_PROGRESS": "1", "OMP_NUM_THREADS": "1"}
        procs.append(subprocess.Popen([sys.executable, "-m", "facts", *argv], env=env, text=True,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    return procs


def finish(procs: list[subprocess.Popen], timeout: float = 120) -> list[tuple[int, str]]:
    """Each process's exit status and stderr; a process still running after ``timeout`` seconds
    (a hang) fails the test, and every rank is killed."""
    try:
        return [(p.wait(timeout=timeout), p.communicate()[1]) for p in procs]
    except subprocess.TimeoutExpired:
        pytest.fail(f"a training process still ran after {timeout} s (a hang)")
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()


class TwoRanksInOne:
    """Makes a one-process :class:`StarGANTrainer` of batch ``B`` train on what ranks 0 and 1 of a
    two-process run draw: its sampler and its target-style and penalty generators are rank 0's,
    and a second set, seeded as rank 1's, draws the second half of every batch."""

    def __init__(self, trainer: StarGANTrainer, monkeypatch: pytest.MonkeyPatch) -> None:
        seed = trainer.cfg.seed
        second = DeviceWindowSampler(trainer.store, "train", B, trainer.device, seed=seed + 1, window=trainer.window)
        self.samplers = [trainer.sampler, second]
        self.targets = [trainer.target_gen, self._generator(stream_seed(seed, 1, 1))]
        self.penalty = [trainer.gp_gen, self._generator(stream_seed(seed, 2, 1))]
        trainer.sampler = self
        targets, penalty = train_stargan.sample_target_styles, train_stargan.gradient_penalty

        def sample_target_styles(styles, sizes, change, mode, generator=None):
            if generator is not self.targets[0]:  # validation's fixed targets
                return targets(styles, sizes, change, mode, generator)
            return torch.cat([targets(s, sizes, change, mode, g) for s, g in zip(styles.chunk(2), self.targets)])

        def gradient_penalty(critic, real, fake, generator=None):
            # The mean over 2B windows is the mean of the two halves' means.
            halves = zip(real.chunk(2), fake.chunk(2), self.penalty)
            return sum(penalty(critic, r, f, g) for r, f, g in halves) / 2

        monkeypatch.setattr(train_stargan, "sample_target_styles", sample_target_styles)
        monkeypatch.setattr(train_stargan, "gradient_penalty", gradient_penalty)

    @staticmethod
    def _generator(seed: int) -> torch.Generator:
        g = torch.Generator()
        g.manual_seed(seed)
        return g

    def sample(self) -> WindowBatch:
        halves = [s.sample() for s in self.samplers]
        return WindowBatch(*(torch.cat(fields) for fields in zip(*halves)))

    def state_dict(self) -> dict:
        return self.samplers[0].state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.samplers[0].load_state_dict(state)

    def load_rank_1(self, state: dict) -> None:
        """Rank 1's streams from a two-process run's resume ``state`` (the trainer restores rank 0's)."""
        rank = state["ranks"][1]
        self.samplers[1].load_state_dict(rank["sampler"])
        self.targets[1].set_state(rank["generators"]["targets"])
        self.penalty[1].set_state(rank["generators"]["penalty"])


def weights(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path).tensors


def max_difference(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k] - b[k]).abs().max()) for k in a)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("parallel")
    store = open_dataset(write_synthetic_store(root / "ds", n_takes=8, frames=90))
    with single_thread():
        VisemeTrainer(load_config(None, TINY + ["steps=2", "val.every=0"]), store, root / "v", CPU).fit()
    cfg = SETTINGS + [f"viseme_checkpoint={root / 'v' / 'final.safetensors'}"]
    return root, store, cfg


@pytest.fixture(scope="module")
def two_process_run(setup):
    root, store, cfg = setup
    run = root / "two"
    argv = ["train", "stargan", "--data", str(store.path), "--run", str(run), *cfg, f"steps={STEPS}"]
    results = finish(start_ranks([argv, argv]))
    for rank, (code, err) in enumerate(results):
        assert code == 0, f"rank {rank}: {err}"
    return run


def one_process(setup, monkeypatch, run: Path, resume_from: Path | None = None) -> Path:
    root, store, cfg = setup
    with single_thread():
        trainer = StarGANTrainer(load_config(None, cfg + [f"steps={STEPS}"]), store, run, CPU)
        both = TwoRanksInOne(trainer, monkeypatch)
        if resume_from is not None:
            trainer.resume(resume_from)
            both.load_rank_1(load_state(RunDir.state_path_for(resume_from)))
        trainer.fit()
    return run / "final.safetensors"


def test_two_processes_equal_one_with_the_same_global_batch(setup, two_process_run, monkeypatch, capsys):
    root = setup[0]
    two = weights(two_process_run / "final.safetensors")
    one = weights(one_process(setup, monkeypatch, root / "one"))
    fresh = weights(RunDir(two_process_run).ckpt_path(2))
    diff = max_difference(one, two)
    with capsys.disabled():
        print(f"\n2 processes vs 1 with the same global batch, {STEPS} steps: max |difference| {diff:.3g}")
    assert diff < TOLERANCE
    assert max_difference(two, fresh) > 100 * TOLERANCE  # and the last two steps did move the weights
    assert not [p.name for p in two_process_run.iterdir() if p.name.startswith(".")]  # no lock, no temporary


def test_a_two_process_checkpoint_resumes_in_one_process(setup, two_process_run, monkeypatch, capsys):
    root = setup[0]
    middle = RunDir(two_process_run).ckpt_path(2)
    resumed = weights(one_process(setup, monkeypatch, root / "resumed", resume_from=middle))
    assert "was saved by 2 training processes and 1 continue it" in capsys.readouterr().err
    diff = max_difference(resumed, weights(two_process_run / "final.safetensors"))
    with capsys.disabled():
        print(f"\n2-process checkpoint of step 2 resumed by 1 process to step {STEPS}: max |difference| {diff:.3g}")
    assert diff < TOLERANCE
