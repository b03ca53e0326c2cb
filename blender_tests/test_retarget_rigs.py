"""Retargeting the bundled sample (its ground truth, 90 frames of seven gestures) onto character rigs built unlike
ours, measured as an animator sees them (``hand_rigs``): a T-pose along −X with zero and with random rolls, the arm
turned 5° about Z, an A-pose 30° down, an FBX import (90° about X, scale 0.01, Mixamo names), a left T-pose along +X
taking the mirrored sample, and a generated Rigify rig in IK and in FK, in every wrist mode. On every frame each
finger bone's direction in the palm frame is within 2° of ours, a fist curls to the palm side, and the palm is
within 2° of where the wrist mode puts it; fingers-only leaves the hand bone as it was."""

from __future__ import annotations

import bpy
import numpy as np
import pytest

from addon.blender.keyframes import write_capture_action
from addon.blender.retarget import detect_bone_map, retarget_capture
from addon.blender.rig import build_hand_rig
from addon.core import rotations
from addon.core.assets import SAMPLE_TRUTH, asset_path
from addon.core.capture_result import CaptureResult
from addon.core.hand_model import default_hand_model
from addon.core.hand_transfer import WRIST_MODES
from blender_tests import hand_rigs
from blender_tests.hand_rigs import MIXAMO, MIXAMO_BARE, UNREAL, VRM, build_character, deform_bones, turn

TOLERANCE_DEG = 2.0


def sample(hand: str) -> CaptureResult:
    """The sample's ground truth, a right hand; mirrored in x for a left one (DESIGN.md, Handedness)."""
    truth = CaptureResult.load(asset_path(SAMPLE_TRUTH))
    if hand == "right":
        return truth
    mirror = np.array([-1.0, 1.0, 1.0])
    return CaptureResult(
        joints_uv=np.stack((truth.image_size[0] - truth.joints_uv[..., 0], truth.joints_uv[..., 1]), axis=-1),
        joints_xyz=truth.joints_xyz * mirror,
        quat_global=rotations.mirror_x(truth.quat_global),
        beta=truth.beta,
        confidence=truth.confidence,
        frame_index=truth.frame_index,
        fps=truth.fps,
        image_size=truth.image_size,
        hand="left",
        root_cam=truth.root_cam * mirror,
    )


def captured_rig(hand: str) -> tuple[bpy.types.Object, list[int]]:
    """Our rig with the sample as its action, and the action's frames."""
    result = sample(hand)
    rig = build_hand_rig(bpy.context.scene.collection, default_hand_model(), result.beta, hand)
    write_capture_action(rig, result, "sample")
    return rig, list(range(1, result.num_frames + 1))


def bake_and_see(
    target: bpy.types.Object, hand: str, wrist: str, measured: dict[str, str] | None = None, arm: str = ""
) -> tuple[hand_rigs.Seen, set[str], list[tuple[str, str]], hand_rigs.HandPose, hand_rigs.HandPose]:
    """Bake the sample onto ``target`` in ``wrist`` mode; what an animator sees (``hand_rigs.Seen``), the keyed
    curves' bone names, the report and the target's hand before and after. ``measured`` renames the mapped bones to
    the ones watched (a Rigify rig's deform bones), ``arm`` names the forearm (``hand_rigs.HandBones``)."""
    source, frames = captured_rig(hand)
    pairs = detect_bone_map(target, hand).for_hand(hand)
    theirs = hand_rigs.hand_bones({ours: (measured or {}).get(name, name) for ours, name in pairs.items()}, hand, arm)
    ours = hand_rigs.observe(source, hand_rigs.OUR_BONES[hand], hand, frames)
    before = hand_rigs.observe(target, theirs, hand, frames)
    messages: list[tuple[str, str]] = []
    action = retarget_capture(source, target, wrist=wrist, report=lambda *message: messages.append(message))
    after = hand_rigs.observe(target, theirs, hand, frames)
    keyed = {
        fcurve.data_path.split('"')[1]
        for strip in action.layers[0].strips
        for bag in strip.channelbags
        for fcurve in bag.fcurves
    }
    seen = hand_rigs.compare(ours, before, after, wrist)
    return seen, keyed, messages, before, after


def assert_seen_as_ours(seen: hand_rigs.Seen) -> None:
    assert seen.fingers <= TOLERANCE_DEG, f"a finger bone is {seen.fingers:.2f}° off in the palm frame"
    assert seen.palm <= TOLERANCE_DEG, f"the palm is turned {seen.palm:.2f}° from where the wrist mode puts it"
    assert seen.fists >= 5 and seen.fist > 0.1, f"a fist's fingertip is {seen.fist:.2f} hand lengths palmar"


CHARACTERS = {
    "t_pose_roll_0": (lambda: build_character(UNREAL, 1, random_rolls=False), "right"),
    "t_pose_random_rolls": (lambda: build_character(VRM, 2), "right"),
    "turned_5_about_z": (lambda: build_character(MIXAMO_BARE, 3, arm_turn=turn((0, 0, 1), 5.0)), "right"),
    "a_pose_30_down": (lambda: build_character(UNREAL, 4, arm_turn=turn((0, 1, 0), -30.0)), "right"),
    "fbx_mixamo": (lambda: build_character(MIXAMO, 5, rotation=(np.pi / 2, 0.0, 0.0), scale=0.01), "right"),
    "left_t_pose": (lambda: build_character(MIXAMO, 6), "left"),
}


@pytest.mark.parametrize("wrist", WRIST_MODES)
@pytest.mark.parametrize("character", list(CHARACTERS))
def test_the_sample_on_character_rigs_looks_as_ours_in_every_wrist_mode(character, wrist):
    build, hand = CHARACTERS[character]
    target = build()
    seen, keyed, _, before, after = bake_and_see(target, hand, wrist)
    assert_seen_as_ours(seen)
    hand_bone = detect_bone_map(target, hand).for_hand(hand)[f"hand.{hand[0].upper()}"]
    assert (hand_bone in keyed) == (wrist != "fingers") and len(keyed) == 15 + (wrist != "fingers")
    if wrist == "fingers":
        assert np.max(np.abs(after.hand - before.hand)) < 1e-6
    else:
        assert np.max(hand_rigs.turn_angles(before.palm, after.palm)) > 30.0  # the sample turns its hand


def test_the_a_pose_arm_points_30_degrees_down():
    target = build_character(UNREAL, 4, arm_turn=turn((0, 1, 0), -30.0))
    bone = target.data.bones["lowerarm_r"]
    direction = np.array(target.matrix_world.to_3x3() @ (bone.tail_local - bone.head_local))
    assert np.degrees(np.arcsin(-direction[2] / np.linalg.norm(direction))) == pytest.approx(30.0)


@pytest.mark.parametrize("wrist", WRIST_MODES)
@pytest.mark.parametrize("state", ["IK", "FK"])
def test_the_sample_on_a_generated_rigify_rig_in_ik_and_fk_looks_as_ours(generated_rigify_rig, state, wrist):
    target = generated_rigify_rig
    target.pose.bones["upper_arm_parent.R"]["IK_FK"] = 0.0 if state == "IK" else 1.0
    pairs = detect_bone_map(target, "right").for_hand("right")
    seen, keyed, messages, before, after = bake_and_see(target, "right", wrist, deform_bones(pairs), "ORG-forearm.R")
    assert_seen_as_ours(seen)
    control = "hand_ik.R" if state == "IK" else "hand_fk.R"
    assert keyed - {control} == {theirs for ours, theirs in pairs.items() if ours != "hand.R"}
    assert (control in keyed) == (wrist != "fingers")
    assert f"the right arm is in {state} (upper_arm_parent.R IK_FK = {0 if state == 'IK' else 1})" in messages[0][1]
    if wrist == "fingers":
        assert np.max(np.abs(after.hand - before.hand)) < 1e-6
    else:
        assert f"the hand is keyed on {control}" in messages[0][1]
        assert np.max(hand_rigs.turn_angles(before.palm, after.palm)) > 30.0


def test_a_left_hand_on_a_generated_rigify_rigs_left_arm(generated_rigify_rig):
    pairs = detect_bone_map(generated_rigify_rig, "left").for_hand("left")
    seen, keyed, _, _, _ = bake_and_see(generated_rigify_rig, "left", "relative", deform_bones(pairs), "ORG-forearm.L")
    assert_seen_as_ours(seen)
    assert "hand_ik.L" in keyed and all(name.endswith(".L") for name in keyed)
