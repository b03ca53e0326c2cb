"""Takes of two hands in real Blender: a keyed rig per side placed as the camera saw them, nothing keyed while a hand
is away, all or nothing, and ``.blend``/``.fbx``/``.bvh`` read back with both hands where FK puts them."""

import bpy
import numpy as np
import pytest

from addon import cli
from addon.blender import apply
from addon.blender.apply import apply_take
from addon.blender.keyframes import LOST_PROPERTY
from addon.blender.output import save_capture_output
from addon.core import bone_space
from addon.core.assets import TWO_HAND_CLIP, TWO_HAND_TRUTH, asset_path
from addon.core.hand_model import default_hand_model
from addon.core.skeleton import ARTICULATED_JOINTS, blender_bone_names
from addon.core.take import Take
from training.render import two_hand_sample

CHECKED_FRAMES = (0, 30, 50, 64, 90, 104)
"""Frames of the sample the bones are compared on: both hands in view, crossing, the left one about to leave, back."""


@pytest.fixture(scope="module")
def truth():
    """The two-hand sample's truth and each hand's FK joints ``{side: (T, 21, 3)}``, camera metres."""
    model = default_hand_model()
    joints = {side: two_hand_sample.posed_hand(model, side)[1] for side in ("right", "left")}
    return Take.load(asset_path(TWO_HAND_TRUTH)), joints


def curves(action):
    return [
        fcurve
        for layer in action.layers
        for strip in layer.strips
        for bag in strip.channelbags
        for fcurve in bag.fcurves
    ]


def worst_offset(rigs_by_side, joints, take, offsets=None):
    """The largest distance, metres, between an evaluated bone head (world space) and its FK joint through the rig's
    axes, over ``CHECKED_FRAMES`` where its hand is in view; ``offsets``: ``{side: (3,)}`` world shift of its rig."""
    scene = bpy.context.scene
    worst = 0.0
    for frame in CHECKED_FRAMES:
        scene.frame_set(scene.frame_start + frame)
        for side, rig in rigs_by_side.items():
            if not take[side].present[frame]:
                continue
            world = np.array(rig.matrix_world)
            expected = joints[side][frame] @ bone_space.CAMERA_TO_BLENDER.T + (offsets or {}).get(side, 0.0)
            for name, joint in zip(blender_bone_names(side), ARTICULATED_JOINTS, strict=True):
                head = world[:3, :3] @ np.array(rig.pose.bones[name].head) + world[:3, 3]
                worst = max(worst, float(np.max(np.abs(head - expected[joint]))))
    return worst


def test_a_rig_per_side_each_with_its_action_where_the_camera_saw_its_hand(truth):
    take, joints = truth
    scene = bpy.context.scene
    rigs = apply_take(scene, take, root_motion=True)
    assert [rig.name for rig in rigs] == ["HandRig.R", "HandRig.L"]
    assert {rig.users_collection[0].name for rig in rigs} == {"hands"}
    assert [rig.animation_data.action.name for rig in rigs] == ["hands.R", "hands.L"]
    assert all(rig.animation_data.action_slot is not None for rig in rigs)
    assert np.allclose(np.array(rigs[0].matrix_world), np.array(rigs[1].matrix_world))
    assert worst_offset(dict(zip(("right", "left"), rigs, strict=True)), joints, take) < 1e-4
    # The left hand is away on frames 65-84 (Blender 66-85): no keys there, a marker and the Action's record.
    left = rigs[1].animation_data.action
    assert {len(fcurve.keyframe_points) for fcurve in curves(left)} == {int(take["left"].present.sum())} == {85}
    assert list(left[LOST_PROPERTY]) == [66, 85] and LOST_PROPERTY not in rigs[0].animation_data.action
    assert [(marker.name, marker.frame) for marker in scene.timeline_markers] == [("no left hand 66-85", 66)]
    cameras = [obj for obj in bpy.data.objects if obj.type == "CAMERA"]
    assert cameras == [scene.camera] and scene.camera.parent == rigs[0]
    assert (scene.frame_start, scene.frame_end) == (1, 105)


def test_without_root_motion_the_rigs_stand_apart_as_the_hands_did_their_midpoint_at_the_cursor(truth):
    take, _ = truth
    cursor = np.array([0.5, -1.0, 0.25])
    rigs = apply_take(bpy.context.scene, take, wrist_at=tuple(cursor))
    median = {side: np.median(take[side].root_cam[take[side].present], axis=0) for side in take.sides}
    places = {side: np.array(rig.location) for side, rig in zip(take.sides, rigs, strict=True)}
    apart = bone_space.CAMERA_TO_BLENDER @ (median["right"] - median["left"])
    assert np.allclose(places["right"] - places["left"], apart, atol=1e-6)
    assert np.allclose(0.5 * (places["right"] + places["left"]), cursor, atol=1e-6)
    assert np.linalg.norm(apart) > 0.1  # the hands were a hand's width or more apart
    bpy.ops.wm.read_factory_settings(use_empty=True)
    rigs = apply_take(bpy.context.scene, take, root_motion=True, wrist_at=tuple(cursor))
    bpy.context.scene.frame_set(1)  # the first frame: both hands in view
    wrists = [
        np.array(rig.matrix_world @ rig.pose.bones[blender_bone_names(side)[0]].head)
        for side, rig in zip(take.sides, rigs, strict=True)
    ]
    assert np.allclose(0.5 * (wrists[0] + wrists[1]), cursor, atol=1e-5)


def test_a_failure_on_the_second_hand_leaves_the_scene_as_it_was(truth, monkeypatch):
    take, _ = truth
    scene = bpy.context.scene
    before = {kind: {item.name for item in getattr(bpy.data, kind)} for kind in apply._DATA_KINDS}
    write = apply.write_capture_action
    calls = []

    def fail_on_the_left(rig, result, *args, **kwargs):
        calls.append(result.hand)
        if result.hand == "left":
            raise RuntimeError("disk on fire")
        return write(rig, result, *args, **kwargs)

    monkeypatch.setattr(apply, "write_capture_action", fail_on_the_left)
    with pytest.raises(RuntimeError, match="disk on fire"):
        apply_take(scene, take, root_motion=True)
    assert calls == ["right", "left"]
    after = {kind: {item.name for item in getattr(bpy.data, kind)} for kind in apply._DATA_KINDS}
    assert after == before and not scene.timeline_markers and scene.camera is None


@pytest.mark.parametrize("suffix", [".blend", ".fbx", ".bvh"])
def test_each_file_carries_both_hands_with_their_motion(tmp_path, truth, suffix):
    take, joints = truth
    path = save_capture_output(take, tmp_path / f"hands{suffix}", root_motion=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if suffix == ".blend":
        bpy.ops.wm.open_mainfile(filepath=str(path))
        rigs = {"right": bpy.data.objects["HandRig.R"], "left": bpy.data.objects["HandRig.L"]}
        assert {rig.animation_data.action.name for rig in rigs.values()} == {"hands.R", "hands.L"}
        assert all(rig.select_get() for rig in rigs.values())
    elif suffix == ".fbx":
        assert bpy.ops.import_scene.fbx(filepath=str(path), anim_offset=0.0) == {"FINISHED"}
        armatures = sorted((obj for obj in bpy.data.objects if obj.type == "ARMATURE"), key=lambda obj: obj.name)
        assert [obj.name for obj in armatures] == ["HandRig.L", "HandRig.R"]
        rigs = {"right": armatures[1], "left": armatures[0]}
        assert len([obj for obj in bpy.data.objects if obj.type == "MESH"]) == 2
        for rig in rigs.values():  # baked on every frame, the left hand's away ones bridged
            assert {len(fcurve.keyframe_points) for fcurve in curves(rig.animation_data.action)} == {105}
    else:
        assert "Frames: 105\n" in path.read_text()
        assert bpy.ops.import_anim.bvh(filepath=str(path), update_scene_duration=True) == {"FINISHED"}
        (rig,) = bpy.data.objects
        names = {bone.name for bone in rig.data.bones}
        assert names == {"__0", *blender_bone_names("right"), *blender_bone_names("left")}
        rigs = {"right": rig, "left": rig}
    assert worst_offset(rigs, joints, take) < 1e-4


def test_the_capture_command_on_the_two_hand_sample_writes_a_blend_with_a_keyed_rig_per_side(tmp_path):
    out = tmp_path / "take.blend"
    command = ["capture", str(asset_path(TWO_HAND_CLIP)), "--hand", "both", "-o", str(out), "--crop-views", "1"]
    assert cli.main(command) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    rigs = sorted((obj for obj in bpy.data.objects if obj.type == "ARMATURE"), key=lambda obj: obj.name)
    assert [rig.name for rig in rigs] == ["HandRig.L", "HandRig.R"]
    assert [rig.animation_data.action.name for rig in rigs] == ["hands.L", "hands.R"]
    for rig, side in zip(rigs, ("left", "right"), strict=True):
        assert {bone.name for bone in rig.data.bones} == set(blender_bone_names(side))
        keyed = {len(fcurve.keyframe_points) for fcurve in curves(rig.animation_data.action)}
        # One key per frame the hand was found on: measured 54 (left) and 96 (right) of 105 with one view.
        assert len(keyed) == 1 and 50 <= keyed.pop() <= 105
    markers = [marker.name for marker in bpy.context.scene.timeline_markers]
    assert any(name.startswith("no left hand ") for name in markers)


def test_the_panels_both_hands_capture_builds_a_rig_per_side_around_the_cursor(registered):
    settings = registered
    settings.filepath, settings.hand, settings.crop_views = str(asset_path(TWO_HAND_CLIP)), "BOTH", "1"
    settings.root_motion = True
    scene = bpy.context.scene
    scene.cursor.location = (0.4, -1.2, 0.3)
    assert bpy.ops.handmocap.capture() == {"FINISHED"}
    rigs = [bpy.data.objects["HandRig.R"], bpy.data.objects["HandRig.L"]]
    assert bpy.context.view_layer.objects.active == rigs[0] and all(rig.select_get() for rig in rigs)
    assert [rig.animation_data.action.name for rig in rigs] == ["hands.R", "hands.L"]
    assert scene.camera is not None and scene.camera.parent == rigs[0]


def test_both_hands_onto_an_existing_rig_is_refused_and_the_button_says_why(registered):
    settings = registered
    settings.filepath, settings.hand, settings.target = str(asset_path(TWO_HAND_CLIP)), "BOTH", "EXISTING"
    bpy.ops.handmocap.build_rig(hand="RIGHT")
    settings.target_rig = bpy.context.view_layer.objects.active
    assert not bpy.ops.handmocap.capture.poll()
    with pytest.raises(RuntimeError, match="Both hands build a new rig per hand"):
        bpy.ops.handmocap.capture()
