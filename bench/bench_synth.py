"""Benchmark ``facts synth``: wall time to write N minutes of corpus, and per-stage costs.

Prints the corpus length, the wall time, the CPU time of all its processes (what the wall
time would be on 2 otherwise idle cores is half of it), the speed-up over real time and the
target ratio (the goal: 30 minutes of corpus in under 2 minutes on 2 cores), then one take's
stage costs
(speech synthesis, animation, CSV, resampling and WAV) to show where the time goes.

    python bench/bench_synth.py                  # 30 minutes, 2 workers
    python bench/bench_synth.py --minutes 5 --workers 1
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("FACTS_NO_PROGRESS", "1")


def _stages() -> dict[str, float]:
    from facts.synth.animate import CONTROL_NAMES, FPS, render_take
    from facts.synth.corpus import CANONICAL_VOICE, style_voice
    from facts.synth.espeak import speak
    from facts.synth.motion import plan_motion
    from facts.synth.phonemap import default_mapper, tokens_for_phones
    from facts.synth.sentences import PANGRAMS
    from facts.synth.styles import EMOTIONS, make_actors
    from facts.synth.timewarp import build_warp
    from facts.toolkit.clip import Clip
    from facts.toolkit.formats import write_clip
    from facts.toolkit.resample import resample_audio
    from facts.toolkit.wav import write_wav

    actor, emotion, mapper = make_actors(1)[0], EMOTIONS["happy"], default_mapper()
    text = PANGRAMS[0]
    out: dict[str, float] = {}
    t = time.perf_counter()
    canon = speak(text, **CANONICAL_VOICE)
    sp = speak(text, **style_voice(actor, emotion))
    out["speech (2 utterances)"] = time.perf_counter() - t
    t = time.perf_counter()
    warp = build_warp(sp.phones, sp.duration, canon.phones, canon.duration, FPS, "s0")
    plan = plan_motion(canon.duration, len(canon.words), actor, np.random.default_rng(0))
    values = render_take(tokens_for_phones(sp.phones, mapper), sp.phones, len(sp.words), mapper, warp, plan, actor,
                         emotion)
    out["animation"] = time.perf_counter() - t
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        write_clip(Clip(values, CONTROL_NAMES, FPS), Path(d) / "a.csv", format="livelinkface")
        out["Live Link Face CSV"] = time.perf_counter() - t
        t = time.perf_counter()
        write_wav(Path(d) / "a.wav", resample_audio(sp.samples, sp.rate, 16000), 16000)
        out["resample + WAV"] = time.perf_counter() - t
    out["take seconds"] = sp.duration
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--actors", type=int, default=3)
    p.add_argument("--emotions", default="neutral,happy,sad")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()

    from facts.synth.corpus import build_corpus

    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        manifest = build_corpus(Path(d) / "corpus", actors=args.actors, emotions=args.emotions.split(","),
                                minutes=args.minutes, seed=0, workers=args.workers)
        wall = time.perf_counter() - t
        cpu = sum(
            getattr(resource.getrusage(who), field)
            for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
            for field in ("ru_utime", "ru_stime")
        )
        info = json.loads((manifest.parent / "corpus.json").read_text(encoding="utf-8"))
    minutes = info["seconds"] / 60
    print(f"corpus: {info['takes']} takes, {minutes:.1f} min of speech, {len(info['sentences'])} sentences")
    print(f"wall time: {wall:.1f} s with {args.workers} workers on {os.cpu_count()} CPUs")
    print(f"speed: {info['seconds'] / wall:.1f}x real time")
    print(f"CPU time (this process and its workers): {cpu:.1f} s, i.e. {cpu / 2:.1f} s on 2 idle cores")
    budget = 120.0 * minutes / 30.0
    print(f"target ratio (wall / {budget:.0f} s budget for {minutes:.1f} min): {wall / budget:.2f} "
          "(below 1 meets the goal)")
    stages = _stages()
    secs = stages.pop("take seconds")
    print(f"one {secs:.1f} s take, per stage:")
    for name, value in stages.items():
        print(f"  {name:24s} {value * 1000:7.1f} ms  ({value / secs * 1000:5.1f} ms per speech second)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
