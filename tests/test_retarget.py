"""Retargeting without Blender: preset names, detection and bone-map files (the transfer maths: test_hand_transfer)."""

from __future__ import annotations

import json

import pytest

from addon.core.errors import HandMocapError
from addon.core.retarget import (
    OUR_BONES,
    PRESETS,
    BoneMap,
    RetargetError,
    bone_map_from_json,
    bone_map_to_json,
    detect_bone_map,
    read_bone_map,
    write_bone_map,
)
from addon.core.skeleton import blender_bone_names


def test_presets_name_every_bone_of_both_hands_after_their_family():
    assert list(PRESETS) == ["rigify", "rigify_metarig", "rigify_org", "rigify_def", "mixamo", "unreal", "vrm"]
    expected = {
        "rigify": {"hand.R": "hand_fk.R", "thumb.01.R": "thumb.01.R", "index.01.L": "f_index.01.L",
                   "little.03.R": "f_pinky.03.R"},
        "rigify_metarig": {"hand.L": "hand.L", "thumb.01.R": "thumb.01.R", "little.03.R": "f_pinky.03.R"},
        "rigify_org": {"hand.L": "ORG-hand.L", "middle.02.L": "ORG-f_middle.02.L"},
        "rigify_def": {"ring.03.R": "DEF-f_ring.03.R", "thumb.01.L": "DEF-thumb.01.L"},
        "mixamo": {"hand.L": "mixamorig:LeftHand", "index.01.L": "mixamorig:LeftHandIndex1",
                   "thumb.03.R": "mixamorig:RightHandThumb3", "little.02.R": "mixamorig:RightHandPinky2"},
        "unreal": {"hand.R": "hand_r", "index.01.L": "index_01_l", "little.03.R": "pinky_03_r",
                   "thumb.01.L": "thumb_01_l"},
        "vrm": {"hand.L": "J_Bip_L_Hand", "index.01.L": "J_Bip_L_Index1", "little.03.R": "J_Bip_R_Little3",
                "thumb.02.R": "J_Bip_R_Thumb2"},
    }  # fmt: skip
    for name, pairs in expected.items():
        preset = PRESETS[name]
        assert set(preset.bones) == set(OUR_BONES) and len(OUR_BONES) == 32
        assert len(set(preset.bones.values())) == 32
        assert {ours: preset.bones[ours] for ours in pairs} == pairs
        assert list(preset.for_hand("left")) == list(blender_bone_names("left"))


@pytest.mark.parametrize("name", list(PRESETS))
def test_detection_picks_the_preset_whose_names_a_rig_has(name):
    rig = [*PRESETS[name].for_hand("left").values(), "spine", "head", "upper_arm.L", "palm.01.L"]
    found = detect_bone_map(rig, "Character")
    assert found.name == name
    assert found.bones == PRESETS[name].for_hand("left")


def test_detection_prefers_rigify_controls_and_follows_a_mixamo_namespace():
    # A generated Rigify rig: FK controls (hand_fk.R, no hand.R), ORG- and DEF- layers, all 16 bones a side.
    generated = [bone for key in ("rigify_def", "rigify_org", "rigify") for bone in PRESETS[key].bones.values()]
    assert "hand.R" not in generated
    found = detect_bone_map(generated)
    assert found.name == "rigify" and found.bones["hand.R"] == "hand_fk.R" and len(found.bones) == 32
    assert detect_bone_map(generated[:64]).name == "rigify_org"  # the controls deleted: ORG before DEF
    assert detect_bone_map([*PRESETS["rigify_metarig"].bones.values(), "palm.01.L"]).name == "rigify_metarig"
    namespaced = [name.replace("mixamorig:", "mixamorig7:") for name in PRESETS["mixamo"].bones.values()]
    found = detect_bone_map(namespaced[:-3])  # a few bones missing
    assert found.name == "mixamo"
    assert found.bones["index.01.L"] == "mixamorig7:LeftHandIndex1" and len(found.bones) == 29


def test_detection_finds_mixamo_bones_without_a_namespace():
    bare = [name.removeprefix("mixamorig:") for name in PRESETS["mixamo"].bones.values()]
    found = detect_bone_map([*bare, "Hips", "Spine"], "Ch36", hand="right")
    assert found.name == "mixamo"
    assert found.bones == {ours: theirs.removeprefix("mixamorig:") for ours, theirs in PRESETS["mixamo"].bones.items()}
    assert found.bones["index.01.R"] == "RightHandIndex1"


def test_an_unmapped_rig_gets_a_message_that_says_what_was_looked_for():
    with pytest.raises(HandMocapError) as error:
        detect_bone_map(["Bone", "Bone.001", "hand.L", "thumb.01.L"], "Robot")
    message = str(error.value)
    assert message.startswith("Robot: no bone map fits its 4 bones")
    for example in ("f_index.01.L", "mixamorig:LeftHandIndex1", "index_01_l", "J_Bip_L_Index1"):
        assert example in message
    assert "Rigify metarig: f_index.01.L … (2 of 16 found)" in message
    assert "Rigify FK controls: f_index.01.L … (1 of 16 found)" in message


def test_an_unmapped_rig_is_told_the_bones_of_the_hand_looked_for():
    with pytest.raises(HandMocapError) as error:
        detect_bone_map(["Bone", "hand.L", "thumb.01.L"], "Robot", hand="right")
    message = str(error.value)
    assert "looked for right-hand bones: Rigify FK controls: f_index.01.R … (0 of 16 found)" in message
    assert "mixamorig:RightHandIndex1" in message and ".L" not in message and "Left" not in message


def test_bone_map_json_round_trip(tmp_path):
    custom = BoneMap("robot", "Robot hand", {"hand.R": "Wrist_R", "index.01.R": "Index_A_R", "thumb.03.L": "T3_L"})
    path = write_bone_map(custom, tmp_path / "maps" / "robot.json")
    assert json.loads(path.read_text())["bones"] == {
        "hand.R": "Wrist_R",
        "index.01.R": "Index_A_R",
        "thumb.03.L": "T3_L",
    }
    assert read_bone_map(path) == custom
    assert bone_map_from_json(bone_map_to_json(PRESETS["vrm"])) == PRESETS["vrm"]


@pytest.mark.parametrize(
    ("bones", "match"),
    [
        ({"index.01.R": "A", "pointer.01.R": "B", "hand.X": "C"}, r"unknown source bones 'pointer.01.R', 'hand.X'"),
        ({"index.01.R": "A", "index.02.R": "A"}, r"target bones A are mapped more than once"),
        ({"index.01.R": ""}, r"no target bone name for index.01.R"),
        ({}, r"'bones' must be a non-empty object"),
    ],
)
def test_bone_map_files_are_checked(tmp_path, bones, match):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"format": "handmocap.bone_map", "version": 1, "bones": bones}))
    with pytest.raises(RetargetError, match=match):
        read_bone_map(path)
    path.write_text("{not json")
    with pytest.raises(RetargetError, match=r"bad.json: not JSON"):
        read_bone_map(path)
    path.write_text(json.dumps({"bones": bones}))
    with pytest.raises(RetargetError, match=r"not a bone map"):
        read_bone_map(path)
