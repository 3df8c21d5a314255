"""The synthetic corpus end to end: files, lip closure on the mesh, styles, pairing, bytes."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from test_synth_animation import arkit_mesh

from facts.cli import main as cli_main
from facts.phonemes.inventory import load_inventory
from facts.phonemes.phone_intervals import aligned_from_intervals
from facts.phonemes.sources.textgrid_source import intervals_from_textgrid
from facts.phonemes.textgrid import read_textgrid
from facts.phonemes.viseme_map import token_visemes
from facts.phonemes.visemes import BILABIAL, VISEMES
from facts.synth.animate import CONTROL_NAMES
from facts.synth.corpus import build_corpus, read_corpus_info, rerender_take
from facts.synth.espeak import speak
from facts.synth.timewarp import corresponding_frames, read_warp
from facts.synth.visemes_pose import OPEN_VISEMES
from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.formats import read_clip
from facts.toolkit.manifest import read_manifest
from facts.toolkit.wav import read_audio

TEXTS = ("Bob bought a map of Bombay for his mum.", "Five blue boots moved past my father.")
EMOTIONS = ("neutral", "happy", "sad", "angry")
OPTIONS = dict(actors=2, emotions=EMOTIONS, texts=TEXTS, seed=0)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    return build_corpus(tmp_path_factory.mktemp("synth") / "corpus", workers=1, **OPTIONS)


@pytest.fixture(scope="module")
def takes(corpus):
    """Per take: (manifest row, clip, TextGrid, warp)."""
    m = read_manifest(corpus)
    return {r.take: (r, read_clip(r.animation), read_textgrid(r.textgrid), read_warp(r.warp)) for r in m.rows}


def test_manifest_lists_every_style_of_every_sentence(corpus, takes):
    m = read_manifest(corpus)
    assert m.style_axes == ("actor", "emotion") and len(m) == 2 * 2 * 4
    assert {r.pair_group for r in m.rows} == {"s0000", "s0001"}
    for r in m.rows:
        assert r.animation.is_file() and r.audio.is_file() and r.textgrid.is_file() and r.warp.is_file()
        assert r.aligned == corpus.parent / "aligned" / f"{r.take}.npz" and r.transcript in TEXTS
        assert r.take == f"{r.pair_group}_{r.styles['actor']}_{r.styles['emotion']}"
    r, clip, tg, warp = takes["s0001_ben_sad"]
    audio = read_audio(r.audio)
    assert audio.rate == 16000 and clip.fps == 60.0 and clip.n_frames == warp.n_frames
    assert clip.n_frames / 60 == pytest.approx(len(audio.samples) / 16000, abs=1 / 60)
    assert tg.xmax == pytest.approx(len(audio.samples) / 16000, abs=1e-3)
    assert [iv.label for iv in tg.tiers["words"] if iv.label] == [
        "Five", "blue", "boots", "moved", "past", "my", "father"]


def test_csvs_are_arkit_52_for_facts_info(takes):
    r, clip, _, _ = takes["s0000_ava_happy"]
    assert clip.n_controls == 61 and clip.names[:2] == ("EyeBlinkLeft", "EyeLookDownLeft")
    out = io.StringIO()
    with redirect_stdout(out):
        assert cli_main(["info", str(r.animation)]) == 0
    text = out.getvalue().lower()
    assert "live link face" in text.replace("-", " ") and "arkit" in text


def _centres(tg, fps, n_frames):
    inv = load_inventory()
    vis = token_visemes(inv.tokens)
    index = {t: i for i, t in enumerate(inv.tokens)}
    for iv in tg.tiers["phones"]:
        if iv.label:
            yield int(vis[index[iv.label]]), min(int(round((iv.start + iv.end) / 2 * fps)), n_frames - 1)


def test_lips_close_for_every_bilabial_and_part_for_open_vowels_in_every_style(takes):
    mesh = arkit_mesh()
    seen = {"closed": 0, "open": 0}
    for take, (_, clip, tg, _) in takes.items():
        gap = mesh.midline_lip_gap(mesh.apply_clip(clip)) * 1000
        for vis, frame in _centres(tg, clip.fps, clip.n_frames):
            if vis == BILABIAL:
                assert gap[frame] < 3.0, f"{take}: lips {gap[frame]:.1f} mm apart at bilabial frame {frame}"
                seen["closed"] += 1
            elif vis in OPEN_VISEMES:
                assert gap[frame] > 8.0, f"{take}: lips only {gap[frame]:.1f} mm apart at {VISEMES[vis]} frame {frame}"
                seen["open"] += 1
    assert seen["closed"] >= 16 * 5 and seen["open"] >= 16 * 2


def _mean(takes, take, name):
    return float(takes[take][1].column(name).mean())


@pytest.mark.parametrize("group", ["s0000", "s0001"])
@pytest.mark.parametrize("actor", ["ava", "ben"])
def test_each_emotion_moves_its_controls_the_intended_way(takes, group, actor):
    def diff(emotion, name):
        return _mean(takes, f"{group}_{actor}_{emotion}", name) - _mean(takes, f"{group}_{actor}_neutral", name)

    def energy(emotion):
        return float(takes[f"{group}_{actor}_{emotion}"][1].column("HeadYaw").std())

    # (the smile gives way around every p b m, and these sentences are full of them)
    assert diff("happy", "MouthSmileLeft") > 0.15 and diff("happy", "CheekSquintRight") > 0.15
    assert diff("sad", "MouthFrownLeft") > 0.2 and diff("sad", "BrowInnerUp") > 0.2
    assert diff("angry", "BrowDownLeft") > 0.3 and diff("angry", "NoseSneerRight") > 0.15
    # dynamics: sad speaks with less jaw and a calmer head, anger with more
    assert diff("sad", "JawOpen") < -0.01 < 0.01 < diff("angry", "JawOpen")
    assert energy("sad") < energy("neutral") < energy("angry")
    # sad speech is slower, so its take is longer
    assert takes[f"{group}_{actor}_sad"][1].n_frames > takes[f"{group}_{actor}_neutral"][1].n_frames


def test_actors_show_their_habits(takes):
    # ava's smile is lopsided to the left; ben raises his brows habitually
    assert _mean(takes, "s0000_ava_happy", "MouthSmileLeft") > _mean(takes, "s0000_ava_happy", "MouthSmileRight") + 0.15
    assert _mean(takes, "s0000_ben_neutral", "BrowInnerUp") > _mean(takes, "s0000_ava_neutral", "BrowInnerUp") + 0.08


def test_pairs_share_phone_timing_through_their_warps(takes):
    inv = load_inventory()
    for group in ("s0000", "s0001"):
        names = [t for t in takes if t.startswith(group)]
        ref = takes[names[0]]
        ref_tokens = _frame_tokens(ref[2], ref[1], inv)
        for other in names[1:]:
            _, clip, tg, warp = takes[other]
            phones_a = [iv for iv in ref[2].tiers["phones"] if iv.label]
            phones_b = [iv for iv in tg.tiers["phones"] if iv.label]
            assert [p.label for p in phones_a] == [p.label for p in phones_b]
            # every phone's centre maps into the same phone of the other take
            for pa, pb in zip(phones_a, phones_b):
                u = ref[3].to_canonical(np.array([(pa.start + pa.end) / 2]))
                t = warp.to_take(u)[0]
                assert pb.start <= t <= pb.end
            # frame for frame, corresponding frames hold the same phone (away from the
            # boundaries, where rounding to the nearest frame may pick the neighbour)
            idx = corresponding_frames(ref[3], warp)
            other_tokens = _frame_tokens(tg, clip, inv)
            edges = np.array([t for iv in ref[2].tiers["phones"] for t in (iv.start, iv.end)])
            inner = np.abs(ref[1].frame_times()[:, None] - edges[None]).min(axis=1) > 1 / ref[1].fps
            assert inner.mean() > 0.4
            assert np.array_equal(ref_tokens[inner], other_tokens[idx][inner])


def _frame_tokens(tg, clip, inv):
    index = {t: i for i, t in enumerate(inv.tokens)}
    out = np.full(clip.n_frames, -1)
    for iv in tg.tiers["phones"]:
        if iv.label:
            f = (clip.frame_times() >= iv.start) & (clip.frame_times() < iv.end)
            out[f] = index[iv.label]
    return out


def test_textgrid_visemes_are_the_ones_the_face_speaks(takes):
    """The TextGrid path of `facts align` gives back the visemes the animation was made from."""
    inv = load_inventory()
    r, clip, tg, _ = takes["s0001_ava_angry"]
    aligned = aligned_from_intervals(intervals_from_textgrid(r.textgrid), clip.frame_times(), clip.fps, inv,
                                     "textgrid", {})
    ids = aligned.viseme_ids()
    # re-speak the take's audio with its style: its phones, through the viseme map, per frame
    from facts.synth.corpus import LEAD_S, TAIL_S, style_voice
    from facts.synth.phonemap import default_mapper, tokens_for_phones
    from facts.synth.styles import EMOTIONS, make_actors

    speech = speak(r.transcript, **style_voice(make_actors(1)[0], EMOTIONS["angry"])).padded(LEAD_S, TAIL_S)
    assert ids[: int(LEAD_S * clip.fps)].max() == 0  # the lead-in is silence
    mapper = default_mapper()
    expect = np.zeros(clip.n_frames, dtype=np.int64)
    t = clip.frame_times()
    for s in tokens_for_phones(speech.phones, mapper):
        expect[(t >= s.start_s - 1e-9) & (t < s.end_s - 1e-9)] = mapper.viseme(s.token)
    assert np.array_equal(ids, expect)
    # the face agrees: lips are closed on the p frames the TextGrid names
    gap = arkit_mesh().midline_lip_gap(arkit_mesh().apply_clip(clip)) * 1000
    assert np.median(gap[ids == BILABIAL]) < 2.0 and np.median(gap[np.isin(ids, OPEN_VISEMES)]) > 10.0


def test_same_seed_same_bytes_with_a_process_pool(corpus, tmp_path):
    # a take's files depend only on its sentence, actor, emotion and seed, so a smaller cast
    # rendered by a pool must reproduce those takes byte for byte
    subset = dict(OPTIONS, actors=1, emotions=("neutral", "angry"))
    again = build_corpus(tmp_path / "again", workers=2, **subset)
    files = sorted(p.relative_to(again.parent) for p in (again.parent / "takes").iterdir())
    assert len(files) == 2 * 2 * 4
    for rel in files:
        assert (corpus.parent / rel).read_bytes() == (again.parent / rel).read_bytes(), rel
    once_more = build_corpus(tmp_path / "once-more", workers=1, **subset)
    assert once_more.read_bytes() == again.read_bytes()
    assert (once_more.parent / "corpus.json").read_bytes() == (again.parent / "corpus.json").read_bytes()


def test_existing_folder_is_refused_and_cli_writes_a_corpus(corpus, tmp_path):
    with pytest.raises(FactsError, match="already exists"):
        build_corpus(corpus.parent, **OPTIONS)
    lines = tmp_path / "s.txt"
    lines.write_text("\ufeffPut the map back.\n\n", encoding="utf-8")
    out = io.StringIO()
    with redirect_stdout(out):
        code = cli_main(["synth", "-o", str(tmp_path / "c"), "--actors", "1", "--emotions", "happy",
                         "--text-file", str(lines)])
    assert code == 0 and "wrote 1 takes" in out.getvalue()
    assert [r.take for r in read_manifest(tmp_path / "c" / "manifest.csv").rows] == ["s0000_ava_happy"]
    assert cli_main(["synth", "-o", str(tmp_path / "d"), "--emotions", "bored", "--sentences", "1"]) == 1
    assert not (tmp_path / "d").exists()


def test_rerender_gives_the_written_take_and_another_plan_changes_only_the_events(corpus, takes):
    folder = corpus.parent
    info = read_corpus_info(folder)
    assert info.seed == 0 and [e.name for e in info.emotions] == list(EMOTIONS) and len(info.actors) == 2
    clip = takes["s0001_ben_sad"][1]
    ours = {n.lower(): i for i, n in enumerate(CONTROL_NAMES)}  # Live Link Face capitalises the names
    shared = [i for i, n in enumerate(clip.names) if n.lower() in ours]
    assert len(shared) >= 52
    order = [ours[clip.names[i].lower()] for i in shared]
    again = rerender_take(folder, "s0001_ben_sad")
    assert again.shape == (clip.n_frames, len(CONTROL_NAMES))
    np.testing.assert_allclose(again[:, order], clip.values[:, shared], atol=1e-4)  # the CSV keeps 6 decimals
    # an actor's emotions share a plan: the happy take's plan renders the sad take unchanged
    np.testing.assert_array_equal(rerender_take(folder, "s0001_ben_sad", plan_of="s0001_ben_happy"), again)
    other = rerender_take(folder, "s0001_ben_sad", plan_of="s0001_ava_neutral")
    changed = np.abs(other - again).max(axis=0) > 1e-6
    assert changed[CONTROL_NAMES.index("eyeBlinkLeft")]
    assert not changed[CONTROL_NAMES.index("jawOpen")] and not changed[CONTROL_NAMES.index("mouthClose")]


def test_rerender_refuses_unknown_takes_and_corpus_versions(corpus, tmp_path):
    folder = corpus.parent
    with pytest.raises(FactsError, match="not in this corpus"):
        rerender_take(folder, "s0001_zed_sad")
    with pytest.raises(FactsError, match="of sentence s0000, not s0001"):
        rerender_take(folder, "s0001_ben_sad", plan_of="s0000_ben_sad")
    doc = json.loads((folder / "corpus.json").read_text())
    (tmp_path / "corpus.json").write_text(json.dumps({**doc, "version": 99}))
    with pytest.raises(FormatError, match="version 99 is not known"):
        read_corpus_info(tmp_path)
    (tmp_path / "corpus.json").write_text(json.dumps({**doc, "schema": "other"}))
    with pytest.raises(FormatError, match="not a facts.synth-corpus file"):
        read_corpus_info(tmp_path)
