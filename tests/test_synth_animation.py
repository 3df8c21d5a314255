"""The articulation model on the ARKit mesh: closure, tuck, pucker, styles, motion, warps."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from facts.phonemes.visemes import VISEMES
from facts.synth.animate import CONTROL_NAMES, FPS, render_take
from facts.synth.coarticulation import apply_closure, articulate, closure_envelope
from facts.synth.espeak import Phone
from facts.synth.motion import blink_curve, plan_motion
from facts.synth.phonemap import default_mapper, tokens_for_phones
from facts.synth.styles import ACTORS, EMOTIONS, get_emotion, make_actors
from facts.synth.timewarp import build_warp, corresponding_frames, read_warp, write_warp
from facts.synth.visemes_pose import PARAMS, TARGETS, to_arkit
from facts.render.blendshape_mesh import BlendshapeMesh
from facts.toolkit.errors import FactsError, FormatError, SchemaVersionError

SAMPLES = Path(__file__).resolve().parents[1] / "samples"
V = {name: i for i, name in enumerate(VISEMES)}
MM = 1000.0


@lru_cache(maxsize=1)
def arkit_mesh() -> BlendshapeMesh:
    """The bundled ARKit face mesh, loaded once per test session (test_synth_corpus uses it too)."""
    return BlendshapeMesh.load(SAMPLES / "meshes" / "arkit-said")


@pytest.fixture(scope="module")
def mesh():
    m = arkit_mesh()
    upper, lower, _ = m.lip_pair
    # the mesh is in metres: the face is about 18 cm tall, and the inner lips sit on the midline
    height = m.neutral[:, 1].max() - m.neutral[:, 1].min()
    assert 0.1 < height < 0.3
    assert abs(m.neutral[upper, 0]) < 1e-6 and abs(m.neutral[lower, 0]) < 1e-6
    assert m.neutral[upper, 1] > m.neutral[lower, 1]
    return m


def gap_mm(mesh, values, names=CONTROL_NAMES):
    return mesh.midline_lip_gap(mesh.apply(values, names)) * MM


def spans_of(*items):
    """(viseme, duration) pairs laid end to end from 0.1 s, as (start, end, viseme)."""
    out, t = [], 0.1
    for vis, dur in items:
        out.append((t, t + dur, V[vis]))
        t += dur
    return out, t + 0.1


def centre_frame(span):
    return int(round((span[0] + span[1]) / 2 * FPS))


@pytest.mark.parametrize("emotion", list(EMOTIONS))
def test_a_short_bilabial_between_open_vowels_closes_in_every_style(mesh, emotion):
    spans, dur = spans_of(("a", 0.14), ("p", 0.04), ("a", 0.14), ("p", 0.012), ("a", 0.16))
    times = np.arange(int(dur * FPS)) / FPS
    em, actor = EMOTIONS[emotion], ACTORS[0]
    art = articulate(spans, times, dur, theta=30 * em.crispness)
    w = to_arkit(art, width=actor.articulation * em.lips, jaw_scale=actor.articulation * em.jaw)
    # a strong style expression on top, then the constraint
    for name, value in em.offsets:
        w[:, list(CONTROL_NAMES).index(name)] += value
    w = np.clip(w, 0, 1)
    open_gap = gap_mm(mesh, w, CONTROL_NAMES[:52])
    assert open_gap[centre_frame(spans[1])] > 3.0  # blending alone does not close it
    closed = apply_closure(w, closure_envelope(spans, times, FPS))
    gap = gap_mm(mesh, closed, CONTROL_NAMES[:52])
    for s in spans:
        if s[2] == V["p"]:
            assert gap[centre_frame(s)] < 3.0
        else:
            assert gap[centre_frame(s)] > 8.0


def test_labiodental_tucks_and_rounded_vowel_puckers():
    spans, dur = spans_of(("i", 0.12), ("f", 0.1), ("u", 0.16), ("t", 0.06), ("u", 0.14))
    times = np.arange(int(dur * FPS)) / FPS
    w = to_arkit(articulate(spans, times, dur))
    col = {n: i for i, n in enumerate(CONTROL_NAMES)}
    f, u = centre_frame(spans[1]), centre_frame(spans[2])
    assert w[f, col["mouthRollLower"]] > 0.3 and w[f, col["mouthRollLower"]] > 3 * w[u, col["mouthRollLower"]]
    assert w[u, col["mouthPucker"]] > 0.5 and w[u, col["mouthFunnel"]] > 0.2
    # anticipatory rounding: the t between two u's keeps the lips rounded
    assert w[centre_frame(spans[3]), col["mouthPucker"]] > 0.4
    # a long vowel reaches its target in its middle
    art = articulate([(0.0, 0.5, V["a"])], np.array([0.25]), 0.5)
    assert art[0, PARAMS.index("jaw")] == pytest.approx(TARGETS[V["a"], PARAMS.index("jaw")], abs=0.02)


def test_render_take_styles_and_pairing(mesh):
    mapper = default_mapper()
    canon = [Phone(0.1, 0.2, "b", 1, 0), Phone(0.2, 0.4, "a", 1, 0), Phone(0.4, 0.5, "m", 0, 0)]
    slow = [Phone(0.1, 0.25, "b", 1, 0), Phone(0.25, 0.55, "a", 1, 0), Phone(0.55, 0.7, "m", 0, 0)]
    actor = make_actors(1)[0]
    plan = plan_motion(0.6, 1, actor, np.random.default_rng(0))
    out = {}
    for phones, dur, emo in ((canon, 0.6, "neutral"), (canon, 0.6, "happy"), (slow, 0.8, "sad")):
        warp = build_warp(phones, dur, canon, 0.6, FPS, "g")
        values = render_take(tokens_for_phones(phones, mapper), phones, 1, mapper, warp, plan, actor, EMOTIONS[emo])
        assert values.shape == (warp.n_frames, len(CONTROL_NAMES)) and values.dtype == np.float32
        gap = gap_mm(mesh, values)
        for p in phones:
            f = int(round((p.start_s + p.end_s) / 2 * FPS))
            assert (gap[f] < 3.0) if p.ipa in "bm" else (gap[f] > 8.0)
        out[emo] = (values, warp)
    col = {n: i for i, n in enumerate(CONTROL_NAMES)}
    assert out["happy"][0][:, col["mouthSmileLeft"]].mean() > out["neutral"][0][:, col["mouthSmileLeft"]].mean() + 0.2
    # the slow take's frames map onto the canonical ones phone for phone
    idx = corresponding_frames(out["sad"][1], out["neutral"][1])
    assert idx[int(0.4 * FPS)] == int(round(0.3 * FPS))


def test_closure_envelope_covers_the_nearest_frame_of_a_tiny_bilabial():
    times = np.arange(60) / FPS
    start = 10.3 / FPS
    env = closure_envelope([(start, start + 0.004, V["p"])], times, FPS)
    assert env[int(round((start + 0.002) * FPS))] == 1.0
    assert env[0] == 0.0 and env[-1] == 0.0


def test_blinks_and_motion_plan_are_seeded():
    curve = blink_curve(np.arange(60) / FPS, [0.2])
    assert curve.max() == pytest.approx(1.0) and curve[:12].max() == 0.0 and curve[-1] == 0.0
    a = plan_motion(10.0, 5, ACTORS[2], np.random.default_rng(1))
    b = plan_motion(10.0, 5, ACTORS[2], np.random.default_rng(1))
    assert np.array_equal(a.blink_times, b.blink_times) and np.array_equal(a.gaze, b.gaze)
    # cara blinks more than ben
    many = len(plan_motion(600.0, 5, ACTORS[2], np.random.default_rng(1)).blink_times)
    few = len(plan_motion(600.0, 5, ACTORS[1], np.random.default_rng(1)).blink_times)
    assert many > 1.8 * few


def test_actor_and_emotion_lookup():
    cast = make_actors(8, seed=2)
    assert len(cast) == 8 and len({a.name for a in cast}) == 8 and len({a.voice for a in cast}) == 8
    assert cast[:5] == list(ACTORS) and make_actors(8, seed=2) == cast
    with pytest.raises(FactsError, match="unknown emotion 'bored'"):
        get_emotion("bored")
    with pytest.raises(FactsError):
        make_actors(0)


def test_warp_file_round_trip_and_errors(tmp_path):
    a = [Phone(0.1, 0.2, "b"), Phone(0.3, 0.5, "a")]
    b = [Phone(0.2, 0.3, "b"), Phone(0.5, 0.9, "a")]
    w = build_warp(b, 1.0, a, 0.6, FPS, "g7")
    assert w.to_canonical(np.array([0.25, 0.7, 1.0])) == pytest.approx([0.15, 0.4, 0.6])
    back = read_warp(write_warp(tmp_path / "w.npz", w))
    assert np.array_equal(back.knots_take, w.knots_take) and back.pair_group == "g7" and back.n_frames == 60
    with np.load(tmp_path / "w.npz") as z:
        assert z["canonical_times"].shape == (60,)
        arrays = dict(z)
    arrays["version"] = np.array(2)
    np.savez(tmp_path / "v2.npz", **arrays)
    with pytest.raises(SchemaVersionError):
        read_warp(tmp_path / "v2.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(2))
    with pytest.raises(FormatError, match="not a facts warp file"):
        read_warp(tmp_path / "other.npz")
    with pytest.raises(FactsError, match="phone 1 is 'o'"):
        build_warp([Phone(0.1, 0.2, "b"), Phone(0.3, 0.5, "o")], 1.0, a, 0.6, FPS, "g7")
