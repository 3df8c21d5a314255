"""Rig profiles (ARKit-52, MetaHuman, custom), name matching, groups, select, retargeting."""

from __future__ import annotations

import numpy as np
import pytest

from facts.toolkit.arkit import ARKIT_52, LIVE_LINK_FACE_ROTATIONS
from facts.toolkit.clip import Clip
from facts.toolkit.errors import FactsError
from facts.toolkit.formats import read_clip
from facts.toolkit.retarget import arkit_to_metahuman, arkit_to_metahuman_weights, to_rig
from facts.toolkit.rigs import control_key, custom_rig, detect_rig, get_rig


@pytest.mark.parametrize("spelling", ["mouthSmileLeft", "MouthSmileLeft", "mouthSmile_L", "MOUTHSMILE_LEFT",
                                      "face:mouthSmileL", "mouth_smile_left"])
def test_spellings_of_one_shape_share_a_key(spelling):
    assert control_key(spelling) == control_key("mouthSmileLeft")
    assert get_rig("arkit").match([spelling]).mapping == {"mouthSmileLeft": spelling}


def test_left_and_right_stay_apart():
    assert control_key("jawLeft") != control_key("jawRight")
    assert control_key("mouthLeft") != control_key("mouthSmileLeft")


def test_profiles_have_their_controls_and_groups():
    arkit, mh = get_rig("ARKit52"), get_rig("metahuman")
    assert get_rig("arkit") is arkit and get_rig("mh") is mh
    assert arkit.controls == ARKIT_52 and len(mh.controls) == 250
    assert all(c.startswith("CTRL_expressions_") for c in mh.controls)
    for rig in (arkit, mh):
        g = rig.groups
        assert set(g["jaw"]) <= set(g["mouth"]) and set(g["lips"]) <= set(g["mouth"])
        assert set(g["mouth"]) == set(g["lips"]) | set(g["jaw"]) | set(g["tongue"])
        assert not set(g["mouth"]) & (set(g["eyes"]) | set(g["brows"]))
        pos = [rig.controls.index(c) for c in g["mouth"]]
        assert pos == sorted(pos) and np.array_equal(rig.group_indices("mouth"), pos)
    assert "jawOpen" in arkit.groups["jaw"] and "mouthSmileLeft" in arkit.groups["lips"]
    assert "eyeBlinkLeft" in arkit.groups["eyes"] and "browInnerUp" in arkit.groups["brows"]
    assert "cheekPuff" in arkit.groups["cheeks"] and "noseSneerLeft" in arkit.groups["nose"]
    assert arkit.groups["head"] == () and len(arkit.groups["mouth"]) == 28
    assert "CTRL_expressions_jawOpen" in mh.groups["mouth"]
    # speech: the mouth's articulation, not the shapes an expression makes
    for rig, said, shown in ((arkit, ("jawOpen", "mouthClose", "mouthFunnel", "mouthLowerDownLeft", "tongueOut"),
                              ("mouthSmileLeft", "mouthFrownRight", "mouthPressLeft", "mouthStretchLeft", "mouthLeft")),
                             (mh, ("jawOpen", "mouthLowerLipDepressL", "mouthFunnelUL", "mouthLipsTogetherUL"),
                              ("mouthCornerPullL", "mouthLipsPressL", "mouthDimpleR", "mouthUp"))):
        prefix = "CTRL_expressions_" if rig is mh else ""
        assert set(rig.groups["speech"]) <= set(rig.groups["mouth"])
        assert all(prefix + c in rig.groups["speech"] for c in said)
        assert not any(prefix + c in rig.groups["speech"] for c in shown)
    assert len(arkit.groups["speech"]) == 16
    assert custom_rig(["JawOpen", "LipPucker", "MouthSmile_L", "mouth_left", "BrowUp"]).groups["speech"] \
        == ("JawOpen", "LipPucker")
    assert "CTRL_expressions_headTurnUpCor" in mh.groups["head"]
    with pytest.raises(FactsError, match="unknown rig"):
        get_rig("rokoko")


def test_live_link_face_columns_detect_as_arkit_with_rotations_extra(samples):
    clip = read_clip(samples / "livelinkface" / "S07-001.csv")
    m = detect_rig(clip.names)
    assert m.profile.name == "arkit" and not m.missing and not m.unknown and m.complete
    assert m.extra == LIVE_LINK_FACE_ROTATIONS
    assert m.mapping["mouthSmileLeft"] == "MouthSmileLeft"


def test_foreign_names_give_a_custom_rig(samples):
    clip = read_clip(samples / "facegood" / "facegood_1114_2_01.csv")
    m = detect_rig(clip.names)
    assert m.profile.name == "custom" and m.profile.controls == clip.names and m.profile.value_range is None
    assert "jaw_thrust_c" in m.profile.groups["jaw"] and "jaw_thrust_c" in m.profile.groups["mouth"]
    assert "eye_blink1_l" in m.profile.groups["eyes"]
    # names that differ only in spelling stay distinct controls of a custom rig
    assert "tongue_Scale_X" in m.profile.controls and "tongue_Scale__X" in m.profile.controls


def test_select_orders_renames_fills_and_refuses(samples):
    clip = read_clip(samples / "livelinkface" / "S07-001.csv")
    arkit = get_rig("arkit").select(clip)
    assert arkit.names == ARKIT_52 and arkit.n_frames == clip.n_frames
    assert np.array_equal(arkit.column("jawRight"), clip.column("JawRight"))
    part = Clip(clip.values[:, :10], clip.names[:10], clip.fps)
    with pytest.raises(FactsError, match=r"control .eyeLookOutRight. is missing \(and 41 more\)"):
        get_rig("arkit").select(part)
    filled = get_rig("arkit").select(part, fill_missing=True)
    assert filled.names == ARKIT_52 and not filled.column("tongueOut").any()
    assert np.array_equal(filled.column("eyeBlinkLeft"), clip.column("EyeBlinkLeft"))


def test_retarget_uses_epics_pose_weights():
    w = arkit_to_metahuman_weights()
    mh, arkit = get_rig("metahuman"), get_rig("arkit")
    assert w.shape == (250, 52) and not w.flags.writeable
    assert w[mh.controls.index("CTRL_expressions_jawOpen"), arkit.controls.index("jawOpen")] == 1.0
    assert w[mh.controls.index("CTRL_expressions_mouthCornerPullL"), arkit.controls.index("mouthSmileLeft")] == 1.0
    assert not w[:, arkit.controls.index("mouthClose")].any()  # absent from Epic's asset
    values = np.zeros((3, 52), np.float32)
    values[1, arkit.controls.index("jawOpen")] = 0.5
    values[2] = 1.0
    out = arkit_to_metahuman(Clip(values, ARKIT_52, 60.0))
    assert out.names == mh.controls and out.fps == 60.0
    assert out.column("CTRL_expressions_jawOpen").tolist() == [0.0, 0.5, 1.0]
    assert out.values.min() >= 0.0 and out.values.max() <= 1.0  # clipped where weights add up


def test_to_rig_selects_retargets_or_refuses(samples):
    clip = read_clip(samples / "livelinkface" / "S07-001.csv")
    assert to_rig(clip, "arkit").names == ARKIT_52
    mh = to_rig(clip, "metahuman")
    assert mh.n_controls == 250 and mh.extras == clip.extras
    with pytest.raises(FactsError, match="no conversion"):
        to_rig(mh, "arkit")
    assert to_rig(mh, "metahuman").names == mh.names


def test_profiles_pickle_for_worker_processes():
    import pickle

    for rig in (get_rig("arkit"), get_rig("metahuman"), detect_rig(["a_L", "a__L", "jaw"]).profile):
        back = pickle.loads(pickle.dumps(rig))
        assert back.name == rig.name and back.controls == rig.controls and dict(back.groups) == dict(rig.groups)
        assert back.match(rig.controls).complete
