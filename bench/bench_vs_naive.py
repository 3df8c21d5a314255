"""FACTS training step against the plain PyTorch loop anyone would write first, in one process.

The reference (:func:`naive_setup`) is a copy of the project's shared reference step (the shape
of yunjey/stargan's solver): G, D and V as residual MLP + ``nn.GRU`` nets with ``nn.Dropout``,
a WGAN-GP critic step every step, and every ``n_critic``-th step a G step with adversarial,
style, L2 cycle and viseme terms. It is timed against
:meth:`facts.train.train_stargan.StarGANTrainer.train_step` on ``bench_train.py``'s synthetic
store at the paper's configuration (hidden 256, batch 32, T 30, n_critic 5, viseme loss). The
two loops alternate in blocks of ``--steps`` D steps, ``--repeats`` times, so both see the same
machine load; it prints the median D steps/s of each, the median of the per-repeat ratios of
wall-clock rates and of CPU-time rates (this process's CPU seconds, steadier than the wall clock
on a loaded machine) and the load average before and after. ``--set`` passes config overrides to facts only (e.g. the
objective-changing options ``gan.gp_every=4`` or ``gan.n_critic=2``); the G steps/s column
shows what such an option does to generator updates.

    python bench/bench_vs_naive.py                          # 1 and 2 threads
    python bench/bench_vs_naive.py --threads 1 --set gan.gp_every=4
    python bench/bench_vs_naive.py --profile                # where facts' step spends its time
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_train import synthetic_store

from facts.datasets.store import open_dataset
from facts.train.checkpoint import save_checkpoint
from facts.train.config import load_config
from facts.train.losses import gradient_penalty
from facts.train.networks import NetSpec, VisemeClassifier
from facts.train.train_stargan import StarGANTrainer
from facts.train.trainer import Env, data_info


class _Res(nn.Module):
    def __init__(self, w: int, p: float) -> None:
        super().__init__()
        self.a, self.b, self.d = nn.Linear(w, w), nn.Linear(w, w), nn.Dropout(p)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return F.leaky_relu(h + self.d(self.b(self.d(F.leaky_relu(self.a(h), 0.2)))), 0.2)


class _Net(nn.Module):
    def __init__(self, n_in: int, n_out: int, hid: int, p: float = 0.4, pool: bool = False,
                 heads: tuple[int, ...] = ()) -> None:
        super().__init__()
        self.inp = nn.Linear(n_in, hid)
        self.enc = nn.Sequential(_Res(hid, p), _Res(hid, p))
        self.gru = nn.GRU(hid, hid, batch_first=True)
        self.dec = nn.Sequential(_Res(hid, p), _Res(hid, p))
        self.pool = pool
        self.out = nn.ModuleList(nn.Linear(hid, k) for k in (heads or (n_out,)))
        self.drop = nn.Dropout(p)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        h = self.enc(self.drop(F.leaky_relu(self.inp(x), 0.2)))
        h, _ = self.gru(h)
        h = self.dec(h)
        if self.pool:
            h = h.mean(1)
        return [o(h) for o in self.out]


def naive_setup(n: int, c: int, hid: int, b: int, n_critic: int = 5) -> Callable[[int], None]:
    """One plain-PyTorch FACTS step ``step(i)`` on a fixed random batch (the reference loop)."""
    G, D, V = _Net(n + c, n, hid), _Net(n, 0, hid, pool=True, heads=(1, c)), _Net(n, 16, hid)
    for p in V.parameters():
        p.requires_grad_(False)
    og = torch.optim.Adam(G.parameters(), 1e-4, betas=(0.5, 0.999))
    od = torch.optim.Adam(D.parameters(), 1e-4, betas=(0.5, 0.999))
    x, s = torch.randn(b, 30, n), torch.randint(0, c, (b,))

    def gen(x: torch.Tensor, code: torch.Tensor) -> torch.Tensor:
        return x + G(torch.cat([x, code[:, None].expand(-1, x.shape[1], -1)], -1))[0]

    def step(i: int) -> None:
        c_org = F.one_hot(s, c).float()
        t = torch.randint(0, c, (b,))
        c_trg = F.one_hot(t, c).float()
        with torch.no_grad():
            fake = gen(x, c_trg)
        cr, lr = D(x)
        cf, _ = D(fake)
        a = torch.rand(b, 1, 1)
        xi = (a * x + (1 - a) * fake).requires_grad_(True)
        (g,) = torch.autograd.grad(D(xi)[0].sum(), xi, create_graph=True)
        gp = ((g.flatten(1).norm(dim=1) - 1) ** 2).mean()
        ld = -cr.mean() + cf.mean() + F.cross_entropy(lr, s) + 10 * gp
        od.zero_grad()
        ld.backward()
        od.step()
        if (i + 1) % n_critic == 0:
            fake = gen(x, c_trg)
            cf, lf = D(fake)
            cyc = gen(fake, c_org)
            vm = F.cross_entropy(V(fake)[0].flatten(0, 1), V(x)[0].argmax(-1).flatten())
            lg = -cf.mean() + F.cross_entropy(lf, t) + 10 * ((cyc - x) ** 2).mean() + vm
            og.zero_grad()
            lg.backward()
            og.step()

    return step


def _load() -> str:
    return f"{os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else "?"


def _time(fn: Callable[[int], None], start: int, steps: int) -> tuple[float, float]:
    """(D steps per wall-clock second, D steps per CPU second of this process) over ``steps`` steps."""
    t, c = time.perf_counter(), time.process_time()
    for i in range(start, start + steps):
        fn(i)
    return steps / (time.perf_counter() - t), steps / (time.process_time() - c)


def compare(trainer: StarGANTrainer, naive: Callable[[int], None], steps: int,
            repeats: int) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """``repeats`` pairs of (facts, naive) rates (wall, CPU), each from a block of ``steps`` D steps."""
    rates = []
    k = 0
    for _ in range(repeats):
        rf = _time(trainer.train_step, k, steps)
        rn = _time(naive, k, steps)
        rates.append((rf, rn))
        k += steps
    return rates


def _cpu_ms(fn: Callable[[], object], reps: int) -> float:
    """Median CPU milliseconds of ``fn()`` over ``reps`` calls (after one warm-up call)."""
    fn()
    times = []
    for _ in range(reps):
        c = time.process_time()
        fn()
        times.append(time.process_time() - c)
    return 1e3 * statistics.median(times)


def phase_table(trainer: StarGANTrainer, reps: int) -> list[tuple[str, float]]:
    """CPU ms per D step of each phase of facts' step (the G step's share divided by n_critic).

    Phases are timed as nested prefixes of the step on one batch (e.g. D forward, then D
    forward + backward) and reported as differences, so they add up to the whole step.
    """
    G, D = trainer.nets["generator"], trainer.nets["discriminator"]
    batch = trainer.sampler.sample()
    x, code = batch.controls, trainer._code(batch.styles)
    with torch.no_grad():
        fake, _ = G(x, code)
    opt = trainer.opts["discriminator"]

    def d_pass(backward: bool) -> None:
        with trainer.autocast():
            critic, logits = D(torch.cat([x, fake]))
        if backward:
            (critic.float().sum() + logits.float().sum()).backward()

    def penalty(backward: bool) -> None:
        gp = gradient_penalty(trainer.penalty_critic, x, fake, trainer.gp_gen)
        if backward:
            gp.backward()

    def g_nograd() -> None:
        with torch.no_grad(), trainer.autocast():
            G(x, code)

    def adam() -> None:
        opt.step()

    n = trainer.cfg.gan.n_critic
    k = iter(range(10**6))
    t = {
        "G forward, no grad (fake for D)": _cpu_ms(g_nograd, reps),
        "D forward, real + fake (2B windows)": _cpu_ms(lambda: d_pass(False), reps),
        "D forward + backward": _cpu_ms(lambda: d_pass(True), reps),
        "penalty: D forward + input gradient": _cpu_ms(lambda: penalty(False), reps),
        "penalty: all": _cpu_ms(lambda: penalty(True), reps),
        "Adam step (D)": _cpu_ms(adam, reps),
        "D step (train_step)": _cpu_ms(lambda: trainer.train_step(n * next(k) + 1), reps),
        "D + G step (train_step)": _cpu_ms(lambda: trainer.train_step(n * next(k) + n - 1), reps),
    }
    d_fwd, pen_fwd = t["D forward, real + fake (2B windows)"], t["penalty: D forward + input gradient"]
    rows = [
        ("G forward, no grad (the fake windows)", t["G forward, no grad (fake for D)"]),
        ("D forward, real + fake", d_fwd),
        ("D backward of the critic and style terms", t["D forward + backward"] - d_fwd),
        ("penalty: D forward + input gradient (create_graph)", pen_fwd),
        ("penalty: double backward", t["penalty: all"] - pen_fwd),
        ("Adam step (D)", t["Adam step (D)"]),
    ]
    rest = t["D step (train_step)"] - sum(v for _, v in rows)
    rows.append(("rest of the D step (sampling, losses, zero_grad)", rest))
    rows.append((f"G step / {n} (G, D, G, V, V forwards, backward, Adam)",
                 (t["D + G step (train_step)"] - t["D step (train_step)"]) / n))
    return rows


def profile_step(trainer: StarGANTrainer, steps: int) -> None:
    """Print where facts' training step spends its CPU time: by phase, then the top ops."""
    from torch.profiler import ProfilerActivity, profile

    rows = phase_table(trainer, max(3, steps))
    total = sum(v for _, v in rows)
    print(f"by phase (CPU ms per D step, medians; total {total:.0f} ms, load {_load()}):")
    for name, ms in rows:
        print(f"  {name:56s} {ms:7.1f} ms {100 * ms / total:5.1f} %")
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for i in range(steps):
            trainer.train_step(i)
    events = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)
    total = sum(e.self_cpu_time_total for e in events) / steps / 1e3
    gemm = sum(e.self_cpu_time_total for e in events if e.key in GEMM_OPS) / steps / 1e3
    print(f"by op (profiler): {total:.0f} ms of op self time per step, {sum(e.count for e in events) / steps:.0f} "
          f"ops/step; matrix products {gemm:.0f} ms ({100 * gemm / total:.0f} %), the rest elementwise, copies "
          "and autograd/dispatch overhead")
    for e in events[:20]:
        ms = e.self_cpu_time_total / steps / 1e3
        print(f"  {e.key[:44]:44s} {ms:7.1f} ms/step {100 * ms / total:5.1f} %  {e.count / steps:7.1f} calls/step")


#: The profiler's names of dense matrix products.
GEMM_OPS = frozenset({"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::matmul", "aten::linear"})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--steps", type=int, default=5, help="D steps per timed block (a multiple of n_critic)")
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="config overrides for facts only")
    ap.add_argument("--profile", action="store_true", help="profile facts' step instead of timing")
    args = ap.parse_args()
    os.environ.setdefault("FACTS_NO_PROGRESS", "1")
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        store = open_dataset(synthetic_store(Path(tmp) / "ds", 52))
        spec = NetSpec("viseme", 52, (3,), hidden=args.hidden)
        vpath = save_checkpoint(Path(tmp) / "v.safetensors", "viseme", {"viseme": VisemeClassifier(spec)},
                                data_info(store), {}, 0)
        cfg = load_config(None, [f"batch_size={args.batch}", f"net.hidden={args.hidden}",
                                 f"viseme_checkpoint={vpath}", "precision=fp32", *args.set])
        for threads in args.threads:
            torch.set_num_threads(threads)
            env = Env(device=torch.device("cpu"), amp=cfg.precision == "bf16")
            trainer = StarGANTrainer(cfg, store, Path(tmp) / f"run{threads}", env)
            for net in trainer.nets.values():
                net.train()
            naive = naive_setup(52, 3, args.hidden, args.batch)
            for i in range(5):
                trainer.train_step(i)
                naive(i)
            if args.profile:
                print(f"threads {threads}, facts {' '.join(args.set) or 'defaults'}")
                profile_step(trainer, args.steps)
                continue
            before = _load()
            rates = compare(trainer, naive, args.steps, args.repeats)
            after = _load()
            med = statistics.median
            rf, rn = med(f[0] for f, _ in rates), med(n[0] for _, n in rates)
            wall = [f[0] / n[0] for f, n in rates]
            cpu = [f[1] / n[1] for f, n in rates]
            options = " ".join(args.set) or "defaults"
            print(f"threads {threads} batch {args.batch} hidden {args.hidden} facts[{options}]: "
                  f"facts {rf:.2f} D steps/s ({rf / cfg.gan.n_critic:.2f} G steps/s, {rf * args.batch:.0f} windows/s), "
                  f"naive {rn:.2f} D steps/s ({rn / 5:.2f} G steps/s); facts/naive wall {med(wall):.2f} "
                  f"(per repeat {' '.join(f'{r:.2f}' for r in wall)}), CPU time {med(cpu):.2f} "
                  f"(per repeat {' '.join(f'{r:.2f}' for r in cpu)}); medians of {args.repeats} x {args.steps} "
                  f"steps, load {before} -> {after}", flush=True)

if __name__ == "__main__":
    main()
