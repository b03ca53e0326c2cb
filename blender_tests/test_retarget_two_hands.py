"""Retargeting a take's two rigs (``HandRig.R``, ``HandRig.L``, the two-hand sample's truth) onto a character's two
hands in one bake, seen as an animator sees them (``hand_rigs``): an FBX-imported Mixamo-named rig and a generated
Rigify rig, both shaped unlike ours. In camera mode, on every frame, each target hand's palm normal is within 0.1° of
its own side's source hand, its fingers' curl (the last bone of each finger against the hand's direction) within
0.1° and every finger bone's direction in the palm frame within 0.1°, while the other side's source curls differently
by over 20° (the hands are not swapped); both hands' keys are in the one new Action. Two rigs of one side are
refused with the target as before, and the panel's Retarget bakes the active rig and the selected rig of its other
hand as the function does."""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import bpy
import numpy as np
import pytest

from addon.blender.apply import apply_take
from addon.blender.keyframes import write_capture_action
from addon.blender.retarget import detect_bone_map, retarget_hands
from addon.blender.rig import build_hand_rig
from addon.core.assets import TWO_HAND_TRUTH, asset_path
from addon.core.hand_model import default_hand_model
from addon.core.retarget import RetargetError
from addon.core.skeleton import FINGERS, SIDE_SUFFIX, blender_bone_names
from addon.core.take import Take
from blender_tests import hand_rigs
from blender_tests.hand_rigs import MIXAMO, build_character, deform_bones

TOLERANCE_DEG = 0.1
"""Degrees. The solve is exact up to the keys' float32 values (0.001° measured), so a tenth of a degree is an error."""
SWAPPED_DEG = 20.0
"""Less than this between a target hand's curls and the other side's source would not show a swap."""
FRAMES = range(1, 106)
"""The sample's 105 frames, as ``apply_take`` keys them (from frame 1)."""


@dataclass(frozen=True)
class Character:
    """A target rig, the bones watched for its mapped ones (``{mapped: watched}``; a Rigify rig's deform bones) and
    the bone each side's hand is keyed on (``{side: bone}``)."""

    rig: bpy.types.Object
    watched: dict[str, str]
    hand_keys: dict[str, str]


def _mixamo(_request: pytest.FixtureRequest) -> Character:
    rig = build_character(MIXAMO, 5, rotation=(np.pi / 2, 0.0, 0.0), scale=0.01)  # as an FBX import stands
    return Character(rig, {}, {"right": "mixamorig:RightHand", "left": "mixamorig:LeftHand"})


def _rigify(request: pytest.FixtureRequest) -> Character:
    rig = request.getfixturevalue("generated_rigify_rig")  # both arms in IK, as generated
    return Character(rig, deform_bones(detect_bone_map(rig).bones), {"right": "hand_ik.R", "left": "hand_ik.L"})


CHARACTERS: dict[str, Callable[[pytest.FixtureRequest], Character]] = {"mixamo_fbx": _mixamo, "rigify": _rigify}


@pytest.fixture(params=list(CHARACTERS))
def character(request: pytest.FixtureRequest) -> Character:
    return CHARACTERS[request.param](request)


@pytest.fixture(scope="module")
def take() -> Take:
    return Take.load(asset_path(TWO_HAND_TRUTH))


def take_rigs(take: Take) -> dict[str, bpy.types.Object]:
    """``{side: rig}``: the take as the capture leaves it, a keyed rig per side, both standing in one camera."""
    return dict(zip(take.sides, apply_take(bpy.context.scene, take, root_motion=True), strict=True))


def curves(action: bpy.types.Action) -> list[bpy.types.FCurve]:
    return [
        fcurve
        for layer in action.layers
        for strip in layer.strips
        for bag in strip.channelbags
        for fcurve in bag.fcurves
    ]


def keyed_bones(action: bpy.types.Action) -> set[str]:
    return {fcurve.data_path.split('"')[1] for fcurve in curves(action)}


def keys_of(action: bpy.types.Action) -> dict[tuple[str, int], np.ndarray]:
    """``{(data path, index): (2K,) [frame, value, …]}`` of every curve."""
    keys = {}
    for fcurve in curves(action):
        co = np.empty(2 * len(fcurve.keyframe_points), dtype=np.float32)
        fcurve.keyframe_points.foreach_get("co", co)
        keys[(fcurve.data_path, fcurve.array_index)] = co
    return keys


def seen(rig: bpy.types.Object, side: str, watched: dict[str, str] | None = None) -> hand_rigs.HandPose:
    """``rig``'s hand of ``side`` over ``FRAMES``: one of our rigs when ``watched`` is ``None``, else the target's
    mapped bones (its map's pairs for the side), each replaced by the bone watched for it."""
    if watched is None:
        return hand_rigs.observe(rig, hand_rigs.OUR_BONES[side], side, FRAMES)
    pairs = detect_bone_map(rig, side).for_hand(side)
    bones = hand_rigs.hand_bones({ours: watched.get(theirs, theirs) for ours, theirs in pairs.items()}, side)
    return hand_rigs.observe(rig, bones, side, FRAMES)


def curls(pose: hand_rigs.HandPose, side: str) -> np.ndarray:
    """``(T, 5)`` degrees: each finger's last bone (thumb … little) against the hand's direction, the palm frame's
    first axis. 0° is a finger straight along the hand; a fist's fingers pass 90°."""
    fingers = blender_bone_names(side)[1:]
    last = [fingers.index(f"{finger}.03.{SIDE_SUFFIX[side]}") for finger in FINGERS]
    return hand_rigs.angles(pose.fingers[:, last], np.array([1.0, 0.0, 0.0]))


def test_both_hands_onto_a_characters_two_hands_in_one_bake_each_following_its_own_side(take, character):
    sources = take_rigs(take)
    target = character.rig
    messages: list[tuple[str, str]] = []
    action = retarget_hands(
        [sources["right"], sources["left"]], target, wrist="camera", report=lambda *message: messages.append(message)
    )
    assert target.animation_data.action == action and action.name == f"hands_{target.name}"
    assert len(action.slots) == 1 and target.animation_data.action_slot == action.slots[0]
    expected = set()
    for side in take.sides:
        pairs = detect_bone_map(target, side).for_hand(side)
        expected |= {theirs for ours, theirs in pairs.items() if not ours.startswith("hand.")}
        expected.add(character.hand_keys[side])
    assert keyed_bones(action) == expected and len(expected) == 32
    assert {len(fcurve.keyframe_points) for fcurve in curves(action)} == {len(FRAMES)}
    assert sum("finger bones keyed" in message for _, message in messages) == 2

    ours = {side: seen(rig, side) for side, rig in sources.items()}
    theirs = {side: seen(target, side, character.watched) for side in take.sides}
    for side, other in (("right", "left"), ("left", "right")):
        normal = hand_rigs.angles(ours[side].palm[..., 1], theirs[side].palm[..., 1])
        curl = np.abs(curls(theirs[side], side) - curls(ours[side], side))
        directions = hand_rigs.angles(ours[side].fingers, theirs[side].fingers)
        assert normal.max() <= TOLERANCE_DEG, f"the {side} palm normal is {normal.max():.2f}° off its source's"
        assert curl.max() <= TOLERANCE_DEG, f"a {side} finger's curl is {curl.max():.2f}° off its source's"
        assert directions.max() <= TOLERANCE_DEG, f"a {side} finger bone is {directions.max():.2f}° off in the palm"
        swapped = np.abs(curls(theirs[side], side) - curls(ours[other], other))
        assert swapped.max() > SWAPPED_DEG, f"the {side} hand curls as the {other} source does ({swapped.max():.1f}°)"


def test_two_rigs_of_one_side_are_refused_and_the_target_is_as_before(take):
    sources = take_rigs(take)
    again = build_hand_rig(bpy.context.scene.collection, default_hand_model(), take["right"].beta, "right")
    write_capture_action(again, take["right"], "again")
    target = build_character(MIXAMO, 5)
    spine = target.pose.bones["mixamorig:Spine"]
    spine.rotation_mode = "XYZ"
    for frame, angle in ((1, 0.0), (20, 0.4)):
        spine.rotation_euler = (angle, 0.0, 0.0)
        spine.keyframe_insert("rotation_euler", frame=frame)
    users = target.animation_data.action
    keys, actions = keys_of(users), {action.name for action in bpy.data.actions}
    modes = {bone.name: bone.rotation_mode for bone in target.pose.bones}
    refusal = f"{sources['right'].name}, {again.name}: more than one right-hand rig; retarget one hand rig per side"
    with pytest.raises(RetargetError, match=f"^{re.escape(refusal)}$"):
        retarget_hands([sources["right"], again], target, wrist="camera")
    assert target.animation_data.action == users and {action.name for action in bpy.data.actions} == actions
    assert keys_of(users).keys() == keys.keys() and all(np.array_equal(keys_of(users)[k], keys[k]) for k in keys)
    assert {bone.name: bone.rotation_mode for bone in target.pose.bones} == modes


def test_the_panels_retarget_bakes_the_active_rig_and_the_selected_rig_of_its_other_hand(registered, take):
    sources = take_rigs(take)
    target = build_character(MIXAMO, 5, rotation=(np.pi / 2, 0.0, 0.0), scale=0.01)
    by_function = keys_of(retarget_hands([sources["right"], sources["left"]], target, wrist="camera"))
    settings = bpy.context.scene.handmocap_retarget
    settings.target_rig, settings.wrist = target, "CAMERA"
    view_layer = bpy.context.view_layer
    for obj in view_layer.objects:
        obj.select_set(obj in sources.values())
    view_layer.objects.active = sources["right"]  # as a Both capture leaves its rigs
    assert bpy.ops.handmocap.retarget_detect() == {"FINISHED"}
    assert {pair.source for pair in settings.pairs} == set(blender_bone_names("right") + blender_bone_names("left"))
    assert bpy.ops.handmocap.retarget() == {"FINISHED"}
    by_panel = keys_of(target.animation_data.action)
    assert by_panel.keys() == by_function.keys() and len(by_panel) == 32 * 4
    assert max(np.max(np.abs(by_panel[key] - by_function[key])) for key in by_panel) < 1e-6
    sources["left"].select_set(False)  # the right hand alone, as one hand retargets
    assert bpy.ops.handmocap.retarget() == {"FINISHED"}
    right = detect_bone_map(target, "right").for_hand("right")
    assert keyed_bones(target.animation_data.action) == set(right.values())
