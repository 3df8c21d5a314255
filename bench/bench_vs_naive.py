"""FACTS training step against the plain PyTorch loop anyone would write first, in one process.

The reference (:func:`naive_setup`) is a copy of the project's shared reference step (the shape
of yunjey/stargan's solver): G, D and V as residual MLP + ``nn.GRU`` nets with ``nn.Dropout``,
a WGAN-GP critic step every step, and every ``n_critic``-th step a G step with adversarial,
style, L2 cycle and viseme terms. It is timed against
:meth:`facts.train.train_stargan.StarGANTrainer.train_step` on ``bench_train.py``'s synthetic
store at the paper's configuration (hidden 256, batch 32, T 30, n_critic 5, viseme loss), for
each facts configuration of :data:`CONFIGS` (the default fp32 step, bf16 autocast with the
penalty in fp32, and in bf16 as well): each repeat times ``--steps`` plain
D steps, each configuration's block, and the plain loop again, and pairs each configuration with
the plain blocks around it, so all see the same machine load. It prints one markdown table: the
median D steps/s of each, the median (min..max) over repeats of the facts/plain ratio of
wall-clock rates and of CPU-time rates (this process's CPU seconds, steadier on a loaded
machine), and the load average before and after. ``--set`` adds a row with config overrides
for facts (e.g. the objective-changing ``gan.gp_every=4`` or ``gan.n_critic=2``; ``--only``
times just that row); ``--profile`` prints where that configuration's step spends its CPU time
(by phase, then the top ops and the share of matrix products).

    python bench/bench_vs_naive.py --threads 1,2                  # the table, about 5 minutes
    python bench/bench_vs_naive.py --threads 1 --only --set gan.gp_every=4
    python bench/bench_vs_naive.py --threads 1 --profile --set precision=bf16 gan.gp_precision=amp
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from facts.datasets.store import open_dataset
from facts.devkit.stores import synthetic_store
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


def compare(trainers: dict[str, StarGANTrainer], naive: Callable[[int], None], steps: int,
            repeats: int) -> dict[str, list[tuple[tuple[float, float], tuple[float, float]]]]:
    """Per facts configuration, ``repeats`` pairs of (facts, plain) rates (wall, CPU).

    Each repeat runs a block of ``steps`` plain D steps, then each configuration's block, then
    the plain loop again; a configuration is paired with the mean of the two plain blocks
    around it in time (ABA), so a change of machine load during a repeat cancels out.
    """
    rates: dict[str, list[tuple[tuple[float, float], tuple[float, float]]]] = {k: [] for k in trainers}
    k = 0
    for _ in range(repeats):
        before = _time(naive, k, steps)
        facts = {}
        for name, trainer in trainers.items():
            facts[name] = _time(trainer.train_step, k, steps)
        k += steps
        after = _time(naive, k, steps)
        k += steps
        plain = ((before[0] + after[0]) / 2, (before[1] + after[1]) / 2)
        for name, r in facts.items():
            rates[name].append((r, plain))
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
    shares: dict[str, float] = {}
    for e in events:
        kind = _op_kind(e.key)
        shares[kind] = shares.get(kind, 0.0) + e.self_cpu_time_total / steps / 1e3
    print(f"by op (profiler, which slows ops down): {total:.0f} ms of self time per step, "
          f"{sum(e.count for e in events) / steps:.0f} recorded calls/step; by kind: "
          + "; ".join(f"{k} {100 * v / total:.0f} %" for k, v in sorted(shares.items(), key=lambda kv: -kv[1])))
    for e in events[:20]:
        ms = e.self_cpu_time_total / steps / 1e3
        print(f"  {e.key[:44]:44s} {ms:7.1f} ms/step {100 * ms / total:5.1f} %  {e.count / steps:7.1f} calls/step")


#: The profiler's names of dense matrix products.
GEMM_OPS = frozenset({"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::matmul", "aten::linear"})


def _op_kind(key: str) -> str:
    """The kind of a profiler row: matrix products, other tensor ops, autograd bookkeeping, Python."""
    if key in GEMM_OPS:
        return "matrix products"
    if key.startswith("autograd::") or "Backward" in key:
        return "autograd nodes and engine"
    if key.startswith("aten::"):
        return "other tensor ops (elementwise, copies, reductions, views)"
    return "Python-level (custom Functions' own code, optimizer, module calls)"


#: The facts configurations the table compares with the plain loop (``--set`` adds one).
CONFIGS: dict[str, list[str]] = {
    "fp32, nn.GRU (the default)": ["precision=fp32"],
    "precision=bf16 (penalty fp32)": ["precision=bf16"],
    "precision=bf16 gan.gp_precision=amp": ["precision=bf16", "gan.gp_precision=amp"],
}


def _spread(values: list[float]) -> str:
    return f"{statistics.median(values):.2f} ({min(values):.2f}..{max(values):.2f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--steps", type=int, default=5, help="D steps per timed block (a multiple of n_critic)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="config overrides for one more facts row (e.g. gan.gp_every=4 or gan.n_critic=2)")
    ap.add_argument("--only", action="store_true", help="time only the --set row (and the plain loop)")
    ap.add_argument("--profile", action="store_true", help="profile facts' step (with --set) instead of timing")
    args = ap.parse_args()
    os.environ.setdefault("FACTS_NO_PROGRESS", "1")
    configs = {} if args.only or args.profile else dict(CONFIGS)
    if args.set or args.only or args.profile:
        configs[" ".join(args.set) or "defaults"] = list(args.set)
    lines = [f"facts StarGANTrainer.train_step against the plain PyTorch loop, same process, hidden {args.hidden}, "
             f"batch {args.batch}, T 30, n_critic 5, viseme loss; D steps/s are medians of {args.repeats} repeats "
             f"of {args.steps} steps; ratios: median (min..max) over repeats, each against the plain blocks "
             "just before and after it", "",
             "| threads | facts | facts D steps/s | plain D steps/s | facts/plain (wall) | facts/plain (CPU time) "
             "| load before, after |",
             "| ---: | --- | ---: | ---: | ---: | ---: | --- |"]
    with tempfile.TemporaryDirectory() as tmp:
        store = open_dataset(synthetic_store(Path(tmp) / "ds", 52))
        spec = NetSpec("viseme", 52, (3,), hidden=args.hidden)
        vpath = save_checkpoint(Path(tmp) / "v.safetensors", "viseme", {"viseme": VisemeClassifier(spec)},
                                data_info(store), {}, 0)
        for threads in [int(t) for t in args.threads.split(",")]:
            torch.set_num_threads(threads)
            trainers = {}
            for name, keys in configs.items():
                torch.manual_seed(0)
                cfg = load_config(None, [f"batch_size={args.batch}", f"net.hidden={args.hidden}",
                                         f"viseme_checkpoint={vpath}", "precision=fp32", *keys])
                env = Env(device=torch.device("cpu"), amp=cfg.precision == "bf16")
                trainer = StarGANTrainer(cfg, store, Path(tmp) / f"run{threads}-{len(trainers)}", env)
                for net in trainer.nets.values():
                    net.train()
                for i in range(5):
                    trainer.train_step(i)
                trainers[name] = trainer
            torch.manual_seed(0)
            naive = naive_setup(52, 3, args.hidden, args.batch)
            for i in range(5):
                naive(i)
            if args.profile:
                print(f"threads {threads}, facts {' '.join(args.set) or 'defaults'}")
                profile_step(next(iter(trainers.values())), args.steps)
                continue
            before = _load()
            rates = compare(trainers, naive, args.steps, args.repeats)
            after = _load()
            med = statistics.median
            for name, rows in rates.items():
                rf, rn = med(f[0] for f, _ in rows), med(n[0] for _, n in rows)
                wall = [f[0] / n[0] for f, n in rows]
                cpu = [f[1] / n[1] for f, n in rows]
                lines.append(f"| {threads} | {name} | {rf:.2f} | {rn:.2f} | {_spread(wall)} | {_spread(cpu)} "
                             f"| {before}, {after} |")
            print("\n".join(lines[-len(rates):]), flush=True)
    if not args.profile:
        print("\n" + "\n".join(lines))


if __name__ == "__main__":
    main()
