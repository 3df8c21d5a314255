"""The articulation model on the ARKit mesh: closure, tuck, pucker, styles, motion, warps."""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from facts.phonemes.visemes import VISEMES
from facts.synth.animate import CONTROL_NAMES, FPS, render_take
from facts.synth.coarticulation import apply_closure, articulate, closure_envelope, interval_envelope, smooth
from facts.synth.espeak import Phone
from facts.synth.motion import blink_curve, plan_motion, render_motion
from facts.synth.phonemap import default_mapper, tokens_for_phones
from facts.synth.styles import ACTORS, CLASSIC_ACTORS, EMOTIONS, get_emotion, make_actors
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


# --- the expressive style set: content-dependent effects --------------------------------------

_CANON = [Phone(0.10, 0.18, "b", 0, 0), Phone(0.18, 0.42, "a", 1, 0), Phone(0.42, 0.50, "m", 0, 0),
          Phone(0.50, 0.70, "uː", 0, 1), Phone(0.70, 0.80, "t", 0, 1), Phone(0.80, 1.05, "a", 1, 2),
          Phone(1.05, 1.12, "p", 0, 2)]
_COL = {n: i for i, n in enumerate(CONTROL_NAMES)}


def _render(emotion, actor, styles="expressive"):
    mapper = default_mapper()
    warp = build_warp(_CANON, 1.3, _CANON, 1.3, FPS, "g")
    plan = plan_motion(1.3, 3, actor, np.random.default_rng(0))
    return render_take(tokens_for_phones(_CANON, mapper), _CANON, 3, mapper, warp, plan, actor,
                       get_emotion(emotion, styles))


@pytest.mark.parametrize("styles", ["expressive", "classic"])
@pytest.mark.parametrize("emotion", list(EMOTIONS))
@pytest.mark.parametrize("actor", range(5))
def test_every_style_of_both_sets_closes_bilabials_and_opens_vowels(mesh, styles, emotion, actor):
    values = _render(emotion, make_actors(5, styles=styles)[actor], styles)
    gap = gap_mm(mesh, values)
    for p in _CANON:
        f = int(round((p.start_s + p.end_s) / 2 * FPS))
        if p.ipa in "bmp":
            assert gap[f] < 3.0, (p, gap[f])
        elif p.ipa == "a":
            assert gap[f] > 8.0, (p, gap[f])


def test_emotions_scale_and_retime_the_articulation():
    actor = ACTORS[3]
    jaw = {e: _render(e, actor)[:, _COL["jawOpen"]].astype(np.float64) for e in ("neutral", "sad", "angry")}
    # amplitude: sad about x0.7 and angry about x1.3 of neutral (peak to peak of the jaw)
    ratio = {e: np.ptp(jaw[e]) / np.ptp(jaw["neutral"]) for e in ("sad", "angry")}
    assert 0.55 < ratio["sad"] < 0.8 and 1.15 < ratio["angry"] < 1.45
    # timing: the sad jaw lags neutral's (cross-correlation peaks at a positive lag)

    def lag(a, b):
        a, b = a - a.mean(), b - b.mean()
        shifts = range(-6, 7)
        return max(shifts, key=lambda k: float(np.dot(np.roll(a, -k), b)))

    assert lag(jaw["sad"], jaw["neutral"]) >= 2
    # and is smoother; anger's onsets are sharper (larger frame-to-frame change)
    speed = {e: np.abs(np.diff(jaw[e])).max() / np.ptp(jaw[e]) for e in jaw}
    assert speed["sad"] < speed["neutral"] < speed["angry"]


def test_the_smile_gives_way_fully_to_rounding_and_closure():
    actor = replace(ACTORS[1], stress_pull=0.0)  # no corner habit on top
    happy = _render("happy", actor)
    classic = _render("happy", CLASSIC_ACTORS[1], "classic")
    smile = happy[:, _COL["mouthSmileLeft"]]
    b, u, a = (int(round((p.start_s + p.end_s) / 2 * FPS)) for p in (_CANON[0], _CANON[3], _CANON[1]))
    assert smile[b] < 0.02 and smile[u] < 0.05 and smile[a] > 0.3
    assert classic[:, _COL["mouthSmileLeft"]][u] > 0.1  # the classic smile only partly yields


def test_actor_habits_follow_phone_classes():
    plain = replace(ACTORS[0], open_vowel_drop=0.0, stress_pull=0.0)
    drop = _render("neutral", replace(plain, open_vowel_drop=0.3)) - _render("neutral", plain)
    pull = _render("neutral", replace(plain, stress_pull=-0.3)) - _render("neutral", plain)
    t = np.arange(len(drop)) / FPS

    def near(phones, margin):
        return np.any([(t > p.start_s - margin) & (t < p.end_s + margin) for p in phones], axis=0)

    lower = drop[:, _COL["mouthLowerDownLeft"]]
    vowels = near([p for p in _CANON if p.ipa == "a"], 0.05)
    assert lower[vowels].max() > 0.2 and np.abs(lower[~vowels]).max() < 1e-6
    stressed = near([p for p in _CANON if p.stress == 1], 0.07)
    right, left = pull[:, _COL["mouthDimpleRight"]], pull[:, _COL["mouthDimpleLeft"]]
    assert right[stressed].max() > 0.2 and np.abs(right[~stressed]).max() < 1e-6 and np.abs(left).max() < 1e-6


def test_emotions_change_blink_and_brow_timing():
    times = np.arange(120) / FPS
    short, long_ = blink_curve(times, [0.5], 0.7), blink_curve(times, [0.5], 1.9)
    assert (long_ > 0.5).sum() > 2 * (short > 0.5).sum()
    actor = replace(make_actors(1)[0], blinks_per_minute=40.0, brow_habit=1.0)
    plan = plan_motion(6.0, 3, actor, np.random.default_rng(4))
    phones = [Phone(0.5 + 2 * w, 0.7 + 2 * w, "a", 1, w) for w in range(3)]
    t = np.arange(360) / FPS
    curves = {}
    for name in ("neutral", "sad", "angry"):
        add, _ = render_motion(plan, actor, get_emotion(name), t, t, lambda x: x, phones, 3)
        curves[name] = add
    blink = {e: curves[e][:, _COL["eyeBlinkLeft"]] for e in curves}
    first = {e: int(np.argmax(blink[e] > 0.5)) for e in blink}
    assert first["sad"] > first["neutral"] > first["angry"]
    inner = {e: curves[e][:, _COL["browInnerUp"]] for e in ("neutral", "sad")}
    assert int(np.argmax(inner["sad"][:100])) > int(np.argmax(inner["neutral"][:100])) + 5
    down = curves["angry"][:, _COL["browDownLeft"]]
    assert int(np.argmax(down[:100] > 0.05)) < int(np.argmax(inner["neutral"][:100] > 0.05))


def test_style_sets_and_their_actors():
    assert get_emotion("sad", "classic").jaw == 0.8 and get_emotion("sad").jaw == 0.7
    assert get_emotion("angry").jaw == pytest.approx(1.3)
    classic = make_actors(7, seed=3, styles="classic")
    assert all(a.open_vowel_drop == 0 and a.stress_pull == 0 for a in classic)
    expressive = make_actors(7, seed=3)
    # the same people, with habits added
    assert [replace(a, open_vowel_drop=0.0, stress_pull=0.0) for a in expressive] == classic
    assert all(a.open_vowel_drop > 0 or a.stress_pull != 0 for a in expressive)
    with pytest.raises(FactsError, match="unknown style set 'loud'"):
        get_emotion("sad", "loud")


def test_interval_envelope_and_smoothing():
    t = np.arange(100) / 100
    env = interval_envelope([(0.3, 0.4)], t, ramp_s=0.05)
    assert env[35] == 1.0 and env[20] == 0.0 and env[50] == 0.0 and 0 < env[27] < 1
    x = np.zeros((41, 2))
    x[20] = 1.0
    y = smooth(x, 3.0)
    assert np.argmax(y[:, 0]) == 20 and y[20, 0] < 0.5 and y[:, 0].sum() == pytest.approx(1.0, rel=0.05)
    np.testing.assert_allclose(y[10:31, 0], y[10:31, 0][::-1], atol=0.05)  # nearly symmetric: no lag
    np.testing.assert_array_equal(smooth(x, 0.0), x)
