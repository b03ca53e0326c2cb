"""Retargeting without Blender: preset names, detection, bone-map files, and the transfer maths on synthetic rigs
whose rest frames, rolls and lengths differ from the source's."""

from __future__ import annotations

import json

import numpy as np
import pytest

from addon.core import rotations
from addon.core.errors import HandMocapError
from addon.core.retarget import (
    OUR_BONES,
    PRESETS,
    BoneMap,
    RetargetError,
    bone_map_from_json,
    bone_map_to_json,
    clamp_angle,
    detect_bone_map,
    posed_rotations,
    read_bone_map,
    retarget_rotations,
    roll_compensation,
    write_bone_map,
)
from addon.core.skeleton import blender_bone_names

Y = np.array([0.0, 1.0, 0.0])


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


def random_rotations(rng, shape):
    return rotations.to_matrix(rotations.normalize(rng.normal(size=(*shape, 4))))


def frames_along(directions, rng):
    """(N, 3, 3) frames with local Y along each direction and a random roll about it."""
    directions = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    swing = rotations.from_two_vectors(np.broadcast_to(Y, directions.shape), directions)
    roll = rotations.from_axis_angle(Y * rng.uniform(-np.pi, np.pi, (len(directions), 1)))
    return rotations.to_matrix(rotations.multiply(swing, roll))


def synthetic_rigs(rng, frames=9):
    """A source chain of 4 bones posed at random, and a target with an extra root (arm), a palm bone between its
    1st and 2nd mapped bones, and rest frames unlike the source's (other directions, random rolls)."""
    source_parents = [-1, 0, 1, 2]
    source_rest = random_rotations(rng, (4,))
    source_local = rotations.normalize(rng.normal(size=(frames, 4, 4)))
    source_posed = posed_rotations(source_rest, source_parents, source_local)
    target_parents = [-1, 0, 1, 2, 3, 4]  # arm, hand, palm, finger 1..3
    target_rest = frames_along(rng.normal(size=(6, 3)), rng)
    target_basis = rotations.normalize(rng.normal(size=(1, 6, 4)))
    target_posed = random_rotations(rng, (frames, 6))  # the evaluated arm, animated
    return source_posed, source_rest, target_parents, target_rest, target_basis, target_posed


def target_world_directions(quats, target_parents, target_rest, target_basis, target_posed, mapped, world):
    """Blender's evaluation of the target written out: mapped bones get ``quats``, the palm its basis, the arm its
    evaluated frame. Returns the world direction (local Y) of every mapped bone, ``(T, N, 3)``."""
    frames = quats.shape[0]
    local = np.broadcast_to(target_basis, (frames, len(target_parents), 4)).copy()
    local[:, mapped] = quats
    local[:, 0] = rotations.from_matrix(np.swapaxes(target_rest[0], -1, -2) @ target_posed[:, 0])
    posed = posed_rotations(target_rest, target_parents, local)
    return world @ posed[:, mapped] @ Y, posed


@pytest.mark.parametrize("seed", range(4))
def test_target_bones_point_where_the_source_bones_point(seed):
    rng = np.random.default_rng(seed)
    source_posed, source_rest, parents, target_rest, basis, evaluated = synthetic_rigs(rng)
    source_world, target_world = random_rotations(rng, (2,))
    mapped = [1, 3, 4, 5]
    quats = retarget_rotations(
        source_posed, source_world, source_rest, target_rest, parents, target_world, mapped, evaluated, basis
    )
    assert quats.shape == (9, 4, 4) and np.allclose(np.linalg.norm(quats, axis=-1), 1.0)
    assert np.all(np.sum(quats[1:] * quats[:-1], axis=-1) >= 0.0)
    directions, _ = target_world_directions(quats, parents, target_rest, basis, evaluated, mapped, target_world)
    assert np.max(np.abs(directions - source_world @ source_posed @ Y)) < 1e-6


def test_roll_compensation_turns_about_the_bone_only_and_keeps_the_targets_roll():
    rng = np.random.default_rng(7)
    source = random_rotations(rng, (20,))
    target = random_rotations(rng, (20,))
    keep = rotations.to_matrix(roll_compensation(source, target))
    assert np.allclose(keep @ Y, Y)
    # Identical directions: the compensated frame is the target's own frame.
    same_direction = source @ rotations.to_matrix(rotations.from_axis_angle(Y * rng.uniform(-3, 3, (20, 1))))
    assert np.allclose(source @ rotations.to_matrix(roll_compensation(source, same_direction)), same_direction)
    # Otherwise the target's X, carried onto our direction along the shortest arc.
    carried = rotations.rotate(rotations.from_two_vectors(target @ Y, source @ Y), target[..., 0])
    assert np.allclose((source @ keep)[..., 0], carried, atol=1e-9)


def test_limits_cut_the_angle_and_bones_below_still_follow():
    rng = np.random.default_rng(3)
    source_posed, source_rest, parents, target_rest, basis, evaluated = synthetic_rigs(rng)
    source_world, target_world = random_rotations(rng, (2,))
    mapped = [1, 3, 4, 5]
    limits = np.array([np.inf, np.radians(10.0), np.inf, np.radians(5.0)])
    quats = retarget_rotations(
        source_posed, source_world, source_rest, target_rest, parents, target_world, mapped, evaluated, basis, limits
    )
    angles = np.linalg.norm(rotations.to_axis_angle(quats), axis=-1)
    assert np.all(angles[:, 1] <= np.radians(10.0) + 1e-9) and np.all(angles[:, 3] <= np.radians(5.0) + 1e-9)
    assert np.any(np.isclose(angles[:, 1], np.radians(10.0)))
    directions, _ = target_world_directions(quats, parents, target_rest, basis, evaluated, mapped, target_world)
    wanted = source_world @ source_posed @ Y
    assert np.max(np.abs(directions[:, [0, 2]] - wanted[:, [0, 2]])) < 1e-6  # unlimited, below a limited bone
    assert np.max(np.abs(directions[:, 1] - wanted[:, 1])) > 1e-3


def test_clamp_angle_keeps_the_axis():
    q = rotations.from_axis_angle(np.array([[0.0, 0.0, 2.0], [0.1, 0.0, 0.0]]))
    clamped = clamp_angle(q, np.array([1.0, 1.0]))
    assert np.allclose(rotations.to_axis_angle(clamped), [[0.0, 0.0, 1.0], [0.1, 0.0, 0.0]])
