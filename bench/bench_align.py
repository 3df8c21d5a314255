"""Benchmark: the toolkit's alignment path against bare onnxruntime, and its peak memory.

Builds (once, into ``--cache``) a random-weight ``Wav2Vec2ForCTC`` the size of wav2vec2-base
(hidden 768, 12 layers, 12 heads, intermediate 3072, the real conv front end, 392 outputs),
exports it with :func:`facts.phonemes.hf_export.export_wav2vec2_ctc`, then for each audio
length runs, each in a fresh subprocess so ``ru_maxrss`` is that run's own peak:

- ``toolkit``: :class:`~facts.phonemes.recogniser.Recogniser` log-probabilities (utterance
  normalisation, chunking, log-softmax), the ``hold`` viseme posterior with the silence
  floor, and interpolation of both to 60 fps animation frames;
- ``bare``: ``session.run`` alone over the same chunks of the same pre-normalised audio.

On a shared machine the two runs' model times drift by several percent, so the toolkit run
also times its own ``session.run`` calls: the time outside them is the toolkit's overhead
measured free of that drift.

Prints the times, the overhead ratio (goal <= 5%) and the peak resident memory per length
(goal: independent of length, apart from the audio and the outputs themselves, whose sizes
are printed). Loading the model has its own peak (onnxruntime parses the file while the
weights are being placed), so besides the process's ``ru_maxrss`` the run's own peak is
read from ``VmHWM`` after resetting it (``/proc/self/clear_refs``) once the model is loaded,
where Linux allows it. Needs ``transformers`` for the one-off export.

usage: python bench/bench_align.py --minutes 1 10 --threads 2
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

BASE = dict(hidden_size=768, num_hidden_layers=12, num_attention_heads=12, intermediate_size=3072)


def build_model(cache: Path) -> Path:
    """Export the wav2vec2-base-sized random model into ``cache`` unless it is there."""
    onnx_path = cache / "onnx" / "phonemes.onnx"
    if onnx_path.is_file():
        return onnx_path
    import torch
    import transformers

    from facts.phonemes.hf_export import export_wav2vec2_ctc

    torch.manual_seed(0)
    config = transformers.Wav2Vec2Config(
        vocab_size=392, conv_dim=(512,) * 7, conv_kernel=(10, 3, 3, 3, 3, 2, 2), conv_stride=(5, 2, 2, 2, 2, 2, 2),
        conv_bias=True, feat_extract_norm="layer", do_stable_layer_norm=True, pad_token_id=0, **BASE,
    )
    hf = cache / "hf"
    transformers.Wav2Vec2ForCTC(config).eval().save_pretrained(str(hf))
    t = time.perf_counter()
    report = export_wav2vec2_ctc(hf, onnx_path, overwrite=True)
    print(f"exported {onnx_path} ({onnx_path.stat().st_size / 2**20:.0f} MiB) in {time.perf_counter() - t:.0f} s, "
          f"parity max |diff| {report.max_abs_diff:.1e}", flush=True)
    return onnx_path


def audio(minutes: float) -> np.ndarray:
    """Noise with a syllable-rate envelope and pauses (deterministic)."""
    n = int(minutes * 60 * 16000)
    rng = np.random.default_rng(0)
    t = np.arange(n) / 16000
    env = 0.2 * (0.6 + 0.4 * np.sin(2 * np.pi * 4 * t)) * (np.sin(2 * np.pi * 0.2 * t) > -0.7)
    return (rng.standard_normal(n) * env).astype(np.float32)


def _reset_peak() -> bool:
    """Reset the kernel's peak-RSS counter for this process (Linux); whether it worked."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _vm_hwm_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class TimedSession:
    """An onnxruntime session that adds up the seconds spent in ``run``."""

    def __init__(self, session) -> None:
        self._session = session
        self.seconds = 0.0

    def run(self, *args, **kwargs):
        t = time.perf_counter()
        try:
            return self._session.run(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t

    def __getattr__(self, name):
        return getattr(self._session, name)


def worker(mode: str, model: Path, minutes: float, threads: int, chunk_s: float, context_s: float) -> dict:
    """One measured run; returns seconds, peak RSS and output sizes."""
    from facts.phonemes.frame_align import animation_frame_times, logprobs_at, n_recogniser_frames, visemes_at
    from facts.phonemes.posterior import PosteriorOptions, frame_energy_db, viseme_posterior
    from facts.phonemes.recogniser import EPS, INPUT, OUTPUT, Recogniser, utterance_stats
    from facts.phonemes.viseme_map import token_visemes

    x = audio(minutes)
    rec = Recogniser(model, threads=threads, provider="cpu", chunk_s=chunk_s, context_s=context_s)
    rss_loaded = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    reset = _reset_peak()
    out_bytes = 0
    model_seconds = float("nan")
    if mode == "bare":
        mean, var = utterance_stats(x)
        chunks = [((x[c.start : c.stop] - mean) / np.sqrt(var + EPS)).astype(np.float32)[None]
                  for c in rec.plan(len(x))]
        t = time.perf_counter()
        for inp in chunks:
            rec.session.run([OUTPUT], {INPUT: inp})
        seconds = time.perf_counter() - t
    else:
        ids = token_visemes(rec.inventory.tokens)
        times = animation_frame_times(int(len(x) / 16000 * 60), 60.0)
        rec.session = timed = TimedSession(rec.session)
        t = time.perf_counter()
        lp = rec.log_probs_16k(x)
        energy = frame_energy_db(x, n_recogniser_frames(len(x)))
        vis = viseme_posterior(lp, ids, rec.inventory.blank, PosteriorOptions(), energy)
        a, b = logprobs_at(lp, times, rec.inventory.blank), visemes_at(vis, times)
        seconds = time.perf_counter() - t
        out_bytes = lp.nbytes + a.nbytes + b.nbytes
        model_seconds = timed.seconds
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    run_peak = _vm_hwm_mib() if reset else float("nan")
    return {"mode": mode, "minutes": minutes, "seconds": seconds, "model_seconds": model_seconds,
            "peak_mib": peak / 1024, "run_peak_mib": run_peak,
            "loaded_mib": rss_loaded / 1024, "audio_mib": x.nbytes / 2**20, "outputs_mib": out_bytes / 2**20,
            "chunks": len(rec.plan(len(x)))}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, nargs="+", default=[1.0, 10.0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--chunk", type=float, default=20.0)
    p.add_argument("--context", type=float, default=1.0)
    p.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "facts-bench" / "wav2vec2-base-random")
    p.add_argument("--worker", choices=("toolkit", "bare"), help=argparse.SUPPRESS)
    p.add_argument("--model", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, args.model, args.minutes[0], args.threads, args.chunk, args.context)))
        return 0
    model = build_model(args.cache)
    results = {}
    for minutes in args.minutes:
        for mode in ("bare", "toolkit"):
            cmd = [sys.executable, __file__, "--worker", mode, "--model", str(model), "--minutes", str(minutes),
                   "--threads", str(args.threads), "--chunk", str(args.chunk), "--context", str(args.context)]
            proc = subprocess.run(cmd, check=True, capture_output=True, text=True)
            r = json.loads(proc.stdout.strip().splitlines()[-1])
            results[(minutes, mode)] = r
            print(f"{mode:8s} {minutes:5.1f} min: {r['seconds']:8.1f} s  peak RSS {r['peak_mib']:7.0f} MiB "
                  f"(load {r['loaded_mib']:.0f}; run {r['run_peak_mib']:.0f}; audio {r['audio_mib']:.0f}, "
                  f"outputs {r['outputs_mib']:.0f} MiB; {r['chunks']} chunks)", flush=True)
        bare, tk = results[(minutes, "bare")], results[(minutes, "toolkit")]
        print(f"  overhead at {minutes:g} min: toolkit / bare = {tk['seconds'] / bare['seconds']:.3f} (goal <= 1.05); "
              f"within the toolkit run, time outside session.run = {tk['seconds'] - tk['model_seconds']:.2f} s "
              f"= {(tk['seconds'] - tk['model_seconds']) / tk['model_seconds']:.2%} of the model's time", flush=True)
    lo, hi = min(args.minutes), max(args.minutes)
    if lo != hi:
        a, b = results[(lo, "toolkit")], results[(hi, "toolkit")]
        data = (b["audio_mib"] + b["outputs_mib"]) - (a["audio_mib"] + a["outputs_mib"])
        for key, what in (("peak_mib", "process peak RSS"), ("run_peak_mib", "peak RSS during the run")):
            print(f"{what} {lo:g} -> {hi:g} min: {a[key]:.0f} -> {b[key]:.0f} MiB ({b[key] - a[key]:+.0f}); "
                  f"audio and outputs grow by {data:.0f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
