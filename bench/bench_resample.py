"""Throughput and stopband of facts' resampler against scipy and soxr, measured in one run.

Run:  python bench/bench_resample.py [--minutes 10] [--repeat 3]

For 48 kHz -> 16 kHz and 44.1 kHz -> 16 kHz it times (best of ``--repeat``) one-shot
resampling of ``--minutes`` of seeded float32 noise by:

* ``facts``: :func:`facts.toolkit.resample.resample_audio`;
* ``scipy same filter``: ``scipy.signal.resample_poly`` given facts' own prototype filter, so
  the attenuation is equal (this is the speed goal: facts within 2x of it);
* ``scipy default``: ``resample_poly`` with its default Kaiser (beta 5) filter;
* ``soxr HQ`` / ``soxr VHQ``: python-soxr at those qualities.

Each method's quality is measured the same way, on 1 s full-scale tones at the input rate,
ignoring 0.1 s at each end: ``stop min`` is the least attenuation ``-20 log10(rms(out) /
rms(in))`` over tones from 1.0 to 2.9 times the output Nyquist (denser near 1.0, all below
0.99 of the input Nyquist), ``stop@0.55fs`` the attenuation of a tone at 0.55 x the output
rate (1.1 x its Nyquist), and ``pass dev`` the largest gain error in dB of tones up to 0.9 x the
output Nyquist. scipy and soxr are benchmark-only dependencies (``pip install 'facts[bench]'``);
methods whose package is missing are skipped.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import numpy as np

from facts.toolkit.resample import design_filter, resample_audio

Method = Callable[[np.ndarray], np.ndarray]


def methods(rate_in: int, rate_out: int) -> dict[str, Method]:
    """The resamplers to compare, each mapping float32 input to output at ``rate_out``."""
    taps, up, down = design_filter(rate_in, rate_out)
    found: dict[str, Method] = {"facts": lambda x: resample_audio(x, rate_in, rate_out)}
    try:
        from scipy.signal import resample_poly
    except ImportError:
        print("scipy not installed: skipping scipy.signal.resample_poly")
    else:
        same = taps.astype(np.float32)
        found["scipy same filter"] = lambda x: resample_poly(x, up, down, window=same)
        found["scipy default"] = lambda x: resample_poly(x, up, down)
    try:
        import soxr
    except ImportError:
        print("soxr not installed: skipping soxr")
    else:
        found["soxr HQ"] = lambda x: soxr.resample(x, rate_in, rate_out, quality="HQ")
        found["soxr VHQ"] = lambda x: soxr.resample(x, rate_in, rate_out, quality="VHQ")
    return found


def best_times(found: dict[str, Method], x: np.ndarray, repeat: int) -> dict[str, float]:
    """Best wall time per method; the runs are interleaved so load changes hit all alike."""
    best = dict.fromkeys(found, float("inf"))
    for _ in range(repeat):
        for name, method in found.items():
            start = time.perf_counter()
            method(x)
            best[name] = min(best[name], time.perf_counter() - start)
    return best


def _tone(f: float, rate: int) -> np.ndarray:
    return np.sin(2 * np.pi * f * np.arange(rate) / rate).astype(np.float32)


def _steady(y: np.ndarray, rate: int) -> np.ndarray:
    edge = rate // 10
    return np.asarray(y, dtype=np.float64)[edge:-edge]


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x, dtype=np.float64))))


def stopband(method: Method, rate_in: int, rate_out: int, factor: float) -> float:
    """Attenuation (dB) of a full-scale tone at ``factor`` x the output Nyquist."""
    x = _tone(factor * rate_out / 2, rate_in)
    return -20 * np.log10(_rms(_steady(method(x), rate_out)) / _rms(x) + 1e-300)


def passband_deviation(method: Method, rate_in: int, rate_out: int) -> float:
    """Largest |gain| in dB of tones up to 0.9 x the output Nyquist (amplitude by least squares)."""
    worst = 0.0
    for f in np.linspace(100, 0.9 * rate_out / 2, 8):
        y = _steady(method(_tone(f, rate_in)), rate_out)
        k = np.arange(y.size)
        basis = np.stack([np.sin(2 * np.pi * f * k / rate_out), np.cos(2 * np.pi * f * k / rate_out)], axis=1)
        coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
        worst = max(worst, abs(20 * np.log10(np.hypot(*coef))))
    return worst


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="audio length to time (default 10)")
    parser.add_argument("--repeat", type=int, default=3, help="timing runs per method; the best counts")
    args = parser.parse_args(argv)
    rate_out = 16000
    factors = (1.0, 1.002, 1.005, 1.01, 1.02, 1.05, 1.1, 1.25, 1.5, 2.0, 2.5, 2.9)
    rng = np.random.default_rng(0)
    print(
        f"numpy {np.__version__}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}, "
        f"OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '(unset)')}"
    )
    for rate_in in (48000, 44100):
        x = (0.25 * rng.standard_normal(int(args.minutes * 60 * rate_in))).astype(np.float32)
        found = methods(rate_in, rate_out)
        print(f"\n{args.minutes:g} min of {rate_in} Hz -> {rate_out} Hz ({x.size} samples, best of {args.repeat})")
        print(f"{'method':<18} {'seconds':>8} {'x realtime':>10} {'facts/this':>10} "
              f"{'stop min':>9} {'stop@0.55fs':>11} {'pass dev':>9}")
        times = best_times(found, x, args.repeat)
        usable = [f for f in factors if f * rate_out / 2 < 0.99 * rate_in / 2]
        for name, method in found.items():
            stops = [stopband(method, rate_in, rate_out, f) for f in usable]
            print(
                f"{name:<18} {times[name]:8.3f} {args.minutes * 60 / times[name]:10.0f} "
                f"{times['facts'] / times[name]:10.2f} {min(stops):7.1f}dB "
                f"{stopband(method, rate_in, rate_out, 1.1):9.1f}dB "
                f"{passband_deviation(method, rate_in, rate_out):7.4f}dB"
            )
        if "scipy same filter" in found:
            head = x[: 10 * rate_in]
            ours, theirs = found["facts"](head), found["scipy same filter"](head)
            n = min(ours.size, theirs.size)  # scipy rounds the length up, facts to nearest
            print(f"facts vs scipy with the same filter, first {head.size / rate_in:g} s: "
                  f"max |difference| {np.abs(ours[:n] - theirs[:n]).max():.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
