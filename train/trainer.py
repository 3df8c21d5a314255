"""The shared training loop, written directly in PyTorch (what people use Lightning for).

:class:`Trainer` owns the machinery; a subclass (``train_viseme``, ``train_style``,
``train_stargan``) builds its networks and optimisers and defines one training step and one
validation pass. The machinery:

- seeding (``seed + rank``), the CPU thread count (``threads``), device choice
  (:func:`resolve_device`: CUDA, then MPS, then CPU, or the config's ``device``), bf16
  autocast (``precision``: by default on CUDA; on the CPU with ``precision=bf16``, where
  AMX or AVX512-BF16 matrix units run it several times faster), optional ``torch.compile``;
- the learning rate as a pure function of the step (:mod:`facts.train.schedule`), gradient
  clipping (:meth:`Trainer.backward_and_step`);
- validation every ``val.every`` steps and at the end, run with the global RNG saved and
  restored so it never changes what training does; a one-line summary per pass;
- metrics in ``metrics.jsonl`` (and TensorBoard when installed), a progress bar with rate
  and ETA;
- checkpoints every ``ckpt.every`` steps, at the end and on Ctrl-C or SIGTERM (the step in
  flight is finished first; a second signal stops at once, without saving; either raises
  :class:`Interrupted`), the last ``ckpt.keep_last`` kept plus
  ``best.safetensors`` by the validation metric (written from the validated weights;
  a copy of the final one when there is no validation);
- a non-finite training loss or weight stops the run with a :class:`FactsError` naming the
  step, writing nothing more (earlier checkpoints stay);
- resume from a run's latest (or a named) checkpoint: networks, optimisers, EMA, step, RNG
  states and data order, so ``N`` steps, resume, ``N`` steps equals ``2N`` steps; metric rows
  logged after that checkpoint (by a run that crashed later; for a fresh start, any) are
  dropped when training starts, so none repeat;
- data parallel over ``torchrun`` processes (``WORLD_SIZE > 1``): the process group starts
  from the environment, rank 0's initial weights are broadcast, and gradients are averaged
  with ``all_reduce`` after each backward pass, which is what DistributedDataParallel does but
  also holds for the critic's double-backward penalty, which DDP's reducer does not support.
  Each rank draws its own batches; rank 0 alone writes files. A rank that dies or fails makes
  the others' next collective fail, and they stop with one line naming the run and the step;
  a checkpoint resumes in another number of processes (:meth:`Trainer.resume`); the caller ends
  the group with :func:`end_env` (a barrier first when every rank finished);
- one writer per run folder: :meth:`Trainer.fit` and :meth:`Trainer.resume` hold the folder's
  lock (:func:`facts.toolkit.folder_lock.folder_lock`; hold it around both to keep another
  writer out between them, as ``facts train`` does).

Raises :class:`~facts.toolkit.errors.FactsError` for unusable data, devices or checkpoints.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import signal
import sys
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from facts.datasets.loader import DeviceWindowSampler
from facts.toolkit.atomic import atomic_file
from facts.toolkit.errors import FactsError, first_sentence
from facts.toolkit.folder_lock import folder_lock
from facts.toolkit.progress import Progress

from .checkpoint import DataInfo, check_controls, load_checkpoint, save_checkpoint
from .config import TrainConfig, config_to_dict, config_to_toml
from .metrics_log import MetricsLog, truncate_metrics
from .networks import NetSpec
from .run_dir import RunDir, load_state, save_state
from .schedule import lr_at, set_lr
from .seeding import capture_rng, restore_rng, seed_everything, stream_seed


def resolve_device(name: str) -> torch.device:
    """``auto`` -> CUDA, then MPS, then CPU; anything else is a torch device string."""
    if name == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda")
        mps = getattr(torch.backends, "mps", None)
        if mps is not None and mps.is_available():
            return torch.device("mps")
        return torch.device("cpu")
    try:
        dev = torch.device(name)
    except RuntimeError:
        raise FactsError(f"device={name!r} is not a device (use auto, cpu, cuda, cuda:1, mps)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise FactsError(f"device={name!r} was asked for but this torch has no CUDA device")
    if dev.type == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise FactsError(f"device={name!r} was asked for but MPS is not available")
    return dev


@dataclass(frozen=True)
class Env:
    """Where this process runs: device, rank and world size, mixed precision."""

    device: torch.device
    rank: int = 0
    world: int = 1
    amp: bool = False

    @property
    def is_main(self) -> bool:
        """Whether this process writes files and prints."""
        return self.rank == 0


def setup_env(cfg: TrainConfig) -> Env:
    """Start the process group when launched by ``torchrun`` and pick this rank's device."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if world > 1:
        import torch.distributed as dist

        local = int(os.environ.get("LOCAL_RANK", "0"))
        if cfg.device in ("auto", "cuda") and torch.cuda.is_available():
            device = torch.device("cuda", local)
            torch.cuda.set_device(device)
        else:
            device = resolve_device(cfg.device)
        if not dist.is_initialized():
            dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    else:
        device = resolve_device(cfg.device)
    amp = cfg.precision == "bf16" or (cfg.precision == "auto" and device.type == "cuda")
    if amp and device.type not in ("cuda", "cpu"):
        raise FactsError(f"precision=bf16 needs a CUDA device or the CPU (running on {device})")
    return Env(device=device, rank=rank, world=world, amp=amp)


def end_env(env: Env, finished: bool) -> None:
    """End the process group :func:`setup_env` started (nothing for one process).

    A rank that exits while another still holds its gloo connections can make that one abort
    at exit ("terminate called without an active exception", status -6) after a run that
    succeeded, so when every rank ``finished`` they first meet at a barrier. After a failure
    there is no barrier (a dead rank would never reach it); the group is still destroyed.
    """
    if env.world <= 1:
        return
    import torch.distributed as dist

    if not dist.is_initialized():
        return
    try:
        if finished:
            dist.barrier()
    finally:
        dist.destroy_process_group()


def data_info(store: Any) -> DataInfo:
    """What checkpoints record about the dataset ``store``."""
    return DataInfo(
        controls=tuple(store.control_names),
        rig=str(store.rig),
        fps=float(store.fps),
        style_axes=tuple((n, tuple(labels)) for n, labels in store.style_axes),
        mean=np.asarray(store.mean, np.float32),
        std=np.asarray(store.std, np.float32),
        minimum=np.asarray(store.min, np.float32),
        maximum=np.asarray(store.max, np.float32),
        fingerprint=str(store.fingerprint),
    )


def net_spec(kind: str, cfg: TrainConfig, store: Any) -> NetSpec:
    """The :class:`NetSpec` of a ``kind`` network for ``store``'s controls and styles."""
    n = cfg.net
    try:
        return NetSpec(
            kind=kind, n_controls=len(store.control_names),
            axis_sizes=tuple(len(labels) for _, labels in store.style_axes),
            hidden=n.hidden, enc_blocks=n.enc_blocks, dec_blocks=n.dec_blocks,
            dropout=n.dropout, leaky_slope=n.leaky_slope,
        )
    except FactsError as e:  # a network too large for this dataset's controls and styles
        raise FactsError(f"{store.path}: {e}") from None


@contextlib.contextmanager
def frozen(module: nn.Module) -> Iterator[None]:
    """Parameters of ``module`` need no gradient inside the block (activations still do)."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


#: The signals that stop training after the step in flight, with a checkpoint: Ctrl-C, and the
#: SIGTERM that schedulers, ``kill`` and ``docker stop`` send before they kill.
STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """Training stopped by a signal (:data:`STOP_SIGNALS`); ``signum`` says which (the CLI
    exits with 128 + it, as a shell reports a process the signal ended)."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__("interrupted" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}")
        self.signum = int(signum)


class _StepBoundaryStop(Interrupted):
    """A stop signal honoured between two steps, where the training state is consistent."""


class _StopFlag:
    """Turns the first stop signal into a request to stop after the current step; a second
    one stops at once."""

    def __init__(self) -> None:
        self.signum: int | None = None
        """The first stop signal that arrived (None: none yet)."""
        self._old: dict[int, Any] = {}

    def __enter__(self) -> "_StopFlag":
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            raise Interrupted(signum)
        self.signum = signum

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


class Trainer:
    """Shared loop; subclasses set :attr:`kind` and implement the hooks below."""

    kind: ClassVar[str] = ""
    """Checkpoint model kind (``viseme``, ``style``, ``stargan``)."""
    default_best: ClassVar[tuple[str, str]] = ("", "max")
    """Default validation metric for ``best.safetensors`` and its direction."""

    def __init__(self, cfg: TrainConfig, store: Any, run_dir: str | Path, env: Env | None = None) -> None:
        self.cfg = cfg
        self.store = store
        self.run = RunDir(run_dir)
        self.env = env or setup_env(cfg)
        self.device = self.env.device
        self.info = data_info(store)
        self.axes = [(n, tuple(labels)) for n, labels in store.style_axes]
        self.axis_sizes = tuple(len(labels) for _, labels in self.axes)
        self.step = 0
        self.best: float | None = None
        self.last_val: dict[str, float] = {}
        self._val_sampler: Any = None
        self._warned_no_val = False
        if cfg.threads < 0:
            raise FactsError(f"threads must be 0 (torch's default) or more, got {cfg.threads}")
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        seed_everything(cfg.seed, self.env.rank)
        self.window = cfg.window or None
        self.sampler = DeviceWindowSampler(
            store, "train", cfg.batch_size, self.device, seed=cfg.seed + self.env.rank, window=self.window
        )
        per_epoch = self.sampler.n_windows / (cfg.batch_size * self.env.world)
        self.total_steps = cfg.steps or max(1, math.ceil(cfg.epochs * per_epoch))
        self.nets: dict[str, nn.Module] = {}
        self.opts: dict[str, torch.optim.Optimizer] = {}
        self.generators: dict[str, torch.Generator] = {}
        self.build()
        self._broadcast_initial_weights()
        self.fwd = {k: (torch.compile(m) if cfg.compile else m) for k, m in self.nets.items()}

    # -- hooks --------------------------------------------------------------------------------
    def build(self) -> None:
        """Create ``self.nets``, ``self.opts`` and any private ``self.generators``."""
        raise NotImplementedError

    def train_step(self, step: int) -> dict[str, torch.Tensor]:
        """One optimisation step; returns metrics as (device) tensors."""
        raise NotImplementedError

    def validate(self) -> dict[str, float]:
        """One pass over the validation windows (networks in eval mode inside)."""
        raise NotImplementedError

    def checkpoint_parts(self) -> dict[str, nn.Module]:
        """Networks written to each checkpoint (name -> module with a ``spec``)."""
        return dict(self.nets)

    def extra_state(self) -> dict[str, Any]:
        """Resume state beyond networks, optimisers, RNG and data order."""
        return {}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`extra_state`."""

    # -- helpers for subclasses -------------------------------------------------------------
    def make_adam(self, module: nn.Module) -> torch.optim.Adam:
        """Adam with the configured betas and weight decay.

        On the CPU the fused implementation (one kernel over all parameters, the same update
        rule; about 4x faster than the per-tensor one at FACTS' sizes, a few percent of a step).
        """
        o = self.cfg.optim
        fused = True if self.device.type == "cpu" else None
        return torch.optim.Adam(module.parameters(), lr=o.lr, betas=(o.beta1, o.beta2), weight_decay=o.weight_decay,
                                fused=fused)

    def make_generator(self, name: str, offset: int) -> torch.Generator:
        """A private, seeded RNG on the training device (saved with the resume state)."""
        gen = torch.Generator(device=self.device)
        gen.manual_seed(stream_seed(self.cfg.seed, offset, self.env.rank))
        self.generators[name] = gen
        return gen

    def autocast(self) -> contextlib.AbstractContextManager:
        """bf16 autocast (CUDA, or the CPU with ``precision=bf16``) when mixed precision is on, else a no-op."""
        if self.env.amp:
            return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def backward_and_step(self, loss: torch.Tensor, name: str) -> None:
        """Backward, average gradients across ranks, clip, and step optimiser ``name``."""
        opt = self.opts[name]
        params = [p for p in self.nets[name].parameters() if p.requires_grad]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.env.world > 1:
            with self._collective() as dist:
                for p in params:
                    if p.grad is not None:
                        dist.all_reduce(p.grad, op=dist.ReduceOp.SUM)
                        p.grad.div_(self.env.world)
        if self.cfg.optim.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, self.cfg.optim.grad_clip)
        opt.step()

    def val_batches(self) -> Iterable[Any]:
        """The validation windows, in order; at most ``val.max_windows`` of them, evenly spaced
        over the split (so every take is represented); none without a validation split."""
        if self._val_sampler is None:
            if len(self.store.window_starts("val", self.window)) == 0:
                if not self._warned_no_val:
                    self._say(f"{self.store.path}: no validation windows; validation is skipped")
                    self._warned_no_val = True
                return []
            self._val_sampler = DeviceWindowSampler(self.store, "val", self.cfg.val.batch_size, self.device,
                                                    seed=self.cfg.seed, window=self.window)
        sampler = self._val_sampler
        n, limit = sampler.n_windows, self.cfg.val.max_windows
        index = torch.arange(n) if not limit or n <= limit else torch.arange(limit) * n // limit
        return (sampler.batch(chunk) for chunk in torch.split(index, self.cfg.val.batch_size))

    # -- machinery -------------------------------------------------------------------------
    @contextlib.contextmanager
    def _collective(self) -> Iterator[Any]:
        """``torch.distributed`` for a collective; its failure (gloo and NCCL raise RuntimeError when
        another rank died or stopped with an error) becomes one line naming the run and the step,
        so every rank stops instead of printing a backend's traceback or waiting."""
        import torch.distributed as dist

        try:
            yield dist
        except RuntimeError as e:
            latest = self.run.latest()
            kept = f"the last checkpoint is {latest}; resume with --resume" if latest else "no checkpoint was written"
            raise FactsError(f"{self.run.path}: step {self.step}: another of the {self.env.world} training processes "
                             f"stopped, so this one stops too ({kept}; {first_sentence(e, 120)})") from None

    def _broadcast_initial_weights(self) -> None:
        if self.env.world <= 1:
            return
        with self._collective() as dist:
            for net in self.nets.values():
                for t in list(net.parameters()) + list(net.buffers()):
                    dist.broadcast(t.data, src=0)

    def lr(self, step: int) -> float:
        """Learning rate of ``step``."""
        o = self.cfg.optim
        return lr_at(step, o.lr, self.total_steps, o.warmup_steps, o.decay_start)

    def best_key(self) -> tuple[str, str]:
        c = self.cfg.ckpt
        if c.best_metric:
            return c.best_metric, c.best_mode
        return self.default_best

    def _run_validation(self) -> dict[str, float]:
        rng = capture_rng()
        try:
            with torch.no_grad():
                metrics = self.validate()
        finally:
            for net in self.nets.values():
                net.train()
            restore_rng(rng)
        self.last_val = metrics
        return metrics

    def _rank_state(self) -> dict[str, Any]:
        """What differs between data-parallel ranks: RNG states and data order."""
        return {
            "rng": capture_rng(),
            "generators": {k: g.get_state() for k, g in self.generators.items()},
            "sampler": self.sampler.state_dict(),
        }

    def _gather_rank_states(self) -> list[dict[str, Any]]:
        mine = self._rank_state()
        if self.env.world <= 1:
            return [mine]
        states: list[Any] = [None] * self.env.world
        with self._collective() as dist:
            dist.all_gather_object(states, mine)
        return states

    def save(self, final: bool = False) -> Path | None:
        """Write the step checkpoint pair (and ``best``/``final``); every rank calls it, rank 0 writes."""
        ranks = self._gather_rank_states()
        if not self.env.is_main:
            return None
        self.run.checkpoints.mkdir(parents=True, exist_ok=True)
        ckpt = self.run.ckpt_path(self.step)
        state = {
            "step": self.step,
            "best": self.best,
            "world": self.env.world,
            "optim": {k: o.state_dict() for k, o in self.opts.items()},
            "ranks": ranks,
            "extra": self.extra_state(),
        }
        self._check_finite_weights()
        save_state(self.run.state_path_for(ckpt), state)
        save_checkpoint(ckpt, self.kind, self.checkpoint_parts(), self.info, config_to_dict(self.cfg),
                        self.step, self.last_val)
        self.run.prune(self.cfg.ckpt.keep_last)
        if final:
            self.run.copy_to(ckpt, self.run.final)
            if self.best is None:  # no validation metric: best is the final one, so pipelines find it
                self.run.copy_to(ckpt, self.run.best)
        return ckpt

    def _update_best(self, metrics: dict[str, float]) -> None:
        """Write ``best.safetensors`` from the networks just validated, when they are the best yet.

        Written at validation time, not copied from the next step checkpoint, so ``best`` always
        holds the weights its metrics belong to, also after a kill and ``--resume`` (which
        replays to the same weights and re-decides).
        """
        key, mode = self.best_key()
        value = metrics.get(key)
        if value is None or not math.isfinite(value):
            return
        if self.best is not None and not (value > self.best if mode == "max" else value < self.best):
            return
        self.best = value
        if self.env.is_main:
            self._check_finite_weights()
            save_checkpoint(self.run.best, self.kind, self.checkpoint_parts(), self.info, config_to_dict(self.cfg),
                            self.step, metrics)

    def _check_finite_weights(self) -> None:
        """Refuse to write a checkpoint of diverged (non-finite) weights."""
        for name, net in self.checkpoint_parts().items():
            for pname, p in net.state_dict().items():
                if p.is_floating_point() and not bool(torch.isfinite(p).all()):
                    self._diverged(f"weight {name}.{pname} became non-finite")

    def _diverged(self, what: str) -> None:
        latest = self.run.latest()
        kept = f"the last good checkpoint is {latest}" if latest else "no checkpoint was written"
        raise FactsError(f"{self.run.path}: step {self.step}: {what}; training stopped, nothing more was saved "
                         f"({kept}; lower optim.lr or check the data)")

    def _locked(self) -> contextlib.AbstractContextManager:
        """The run folder's lock (:mod:`facts.toolkit.folder_lock`), held by the main process only:
        a second writer of the folder, another process or this one, is refused. Nested inside a
        caller's own ``folder_lock`` of the run (the CLI's), it holds that one."""
        return folder_lock(self.run.path, "training run", enabled=self.env.is_main, reentrant=True)

    def resume(self, ckpt_path: str | Path | None = None) -> Path:
        """Restore everything from ``ckpt_path`` (default: the run's latest checkpoint), holding
        the run folder's lock."""
        with self._locked():
            return self._resume(ckpt_path)

    def _resume(self, ckpt_path: str | Path | None) -> Path:
        path = self.run.resume_target(ckpt_path)
        ckpt = load_checkpoint(path)
        if ckpt.kind != self.kind:
            raise FactsError(f"{path}: a {ckpt.kind} checkpoint cannot resume a {self.kind} run")
        check_controls(ckpt, self.info.controls, f"dataset {self.store.path}")
        for name, net in self.checkpoint_parts().items():
            if ckpt.specs.get(name) != net.spec:
                raise FactsError(f"{path}: network {name!r} was built with other hyperparameters "
                                 f"({ckpt.specs.get(name)}) than this configuration ({net.spec})")
            net.load_state_dict(ckpt.state_dict(name))
        state_path = self.run.state_path_for(path)
        state = load_state(state_path)
        try:
            self._restore(path, state)
        except (KeyError, IndexError, TypeError, ValueError, RuntimeError) as e:
            raise FactsError(f"{state_path}: a resume state that does not fit this run ({first_sentence(e)})") from None
        self.last_val = dict(ckpt.metrics)
        return path

    def _restore(self, path: Path, state: dict[str, Any]) -> None:
        """Optimisers, step, best and this rank's streams from resume ``state`` (of checkpoint ``path``).

        Another number of processes may continue a run: the weights and optimisers are the
        same on every rank, so they carry over; rank r takes saved rank r's RNG, generators and
        data order, and a rank the saved run did not have starts its streams as a new run's
        rank r would (as does a generator the saved run's options did not need, e.g. one turned
        on to continue it). The global batch is then ``batch_size`` times the new number of processes.
        """
        saved = int(state["world"])
        if saved != self.env.world:
            b, world = self.cfg.batch_size, self.env.world
            self._say(f"note: {path} was saved by {saved} training processes and {world} continue it: each step "
                      f"now trains on {world} x {b} windows instead of {saved} x {b}")
        for name, opt in self.opts.items():
            opt.load_state_dict(state["optim"][name])
        ranks = state["ranks"]
        if self.env.rank < len(ranks):
            mine = ranks[self.env.rank]
            for name, gen in self.generators.items():
                if name in mine["generators"]:  # one the saved run had no use for starts as a new run's
                    gen.set_state(mine["generators"][name])
            self.sampler.load_state_dict(mine["sampler"])
            restore_rng(mine["rng"])
        self.load_extra_state(state["extra"])
        self.step = int(state["step"])
        self.best = state["best"]

    def _stop_everywhere(self, signum: int | None) -> int:
        """The stop signal any rank received (0: none); all ranks must stop at the same step."""
        if self.env.world <= 1:
            return signum or 0
        flag = torch.tensor([float(signum or 0)], device=self.device)
        with self._collective() as dist:
            dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        return int(flag.item())

    def _say(self, text: str) -> None:
        if not self.env.is_main:
            return
        tty = hasattr(sys.stderr, "isatty") and sys.stderr.isatty()
        sys.stderr.write(("\r\x1b[K" if tty else "") + text + "\n")
        sys.stderr.flush()

    def _write_config(self) -> None:
        if self.env.is_main:
            with atomic_file(self.run.config) as tmp:
                tmp.write_text(config_to_toml(self.cfg), encoding="utf-8")

    def fit(self) -> Path | None:
        """Train from the current step to ``total_steps``, holding the run folder's lock; returns
        the final checkpoint (rank 0)."""
        with self._locked():
            return self._fit()

    def _fit(self) -> Path | None:
        cfg = self.cfg
        self._write_config()
        if self.env.is_main:
            # Rows past the step training starts from were logged by a run killed before its next
            # checkpoint (for a fresh start: before its first); they are logged again.
            truncate_metrics(self.run.path / "metrics.jsonl", self.step)
        log = MetricsLog(self.run.path, enabled=self.env.is_main, tensorboard=cfg.log.tensorboard)
        for net in self.nets.values():
            net.train()
        start = self.step
        if start >= self.total_steps:
            raise FactsError(f"{self.run.path}: already at step {start} of {self.total_steps}; "
                             f"raise steps= to train further")
        last: Path | None = None
        try:
            stream = sys.stderr if self.env.is_main else io.StringIO()
            desc = f"train {self.kind}" + (f" from step {start}" if start else "")
            with _StopFlag() as stop, Progress(self.total_steps - start, desc=desc, unit="step", stream=stream) as bar:
                while self.step < self.total_steps:
                    lr = self.lr(self.step)
                    set_lr(self.opts.values(), lr)
                    metrics = self.train_step(self.step)
                    self.step += 1
                    done = self.step == self.total_steps
                    if self.step % max(cfg.log.every, 1) == 0 or done:
                        row = {k: float(v) for k, v in metrics.items()}
                        row["lr"] = lr
                        log.write(self.step, "train", row)
                        bad = [k for k, v in row.items() if not math.isfinite(v)]
                        if bad:
                            self._diverged(f"training loss {bad[0]} became {row[bad[0]]}")
                        bar.postfix = " ".join(f"{k} {v:.3g}" for k, v in list(row.items())[:3])
                    if (cfg.val.every and self.step % cfg.val.every == 0) or done:
                        val = self._run_validation()
                        if val:
                            self._update_best(val)
                            log.write(self.step, "val", val)
                            self._say(f"step {self.step}/{self.total_steps} val " +
                                      " ".join(f"{k} {v:.4g}" for k, v in val.items()))
                    if done:
                        last = self.save(final=True)
                    elif cfg.ckpt.every and self.step % cfg.ckpt.every == 0:
                        last = self.save()
                    bar.update(1)
                    signum = self._stop_everywhere(stop.signum)
                    if signum:
                        raise _StepBoundaryStop(signum)
        except _StepBoundaryStop as e:
            # A mid-step interrupt (a second signal) is not caught here: its state is half-updated.
            if self.step < self.total_steps:
                saved = self.save()
                self._say(f"{e} at step {self.step}; saved {saved} (resume with --resume)")
            raise
        finally:
            log.close()
        return last

