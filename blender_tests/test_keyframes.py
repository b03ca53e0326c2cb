"""Keyframes in real Blender: the convention test (evaluated bones and skinned mesh = FK of known poses, right
and left), keys read back as written, the user's actions untouched, and all-or-nothing ``apply_capture``."""

import dataclasses

import bpy
import numpy as np
import pytest
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

from addon.blender import apply
from addon.blender.apply import apply_capture
from addon.blender.keyframes import (
    LINEAR,
    KeyframeError,
    capture_frames,
    location_path,
    rest_axes,
    rotation_path,
    write_capture_action,
)
from addon.blender.rig import build_hand_rig
from addon.core import bone_space, kinematics, rotations
from addon.core.capture_result import CaptureResult
from addon.core.hand_model import default_hand_model
from addon.core.skeleton import ARTICULATED_JOINTS, ARTICULATED_TAIL, PALM_BONES, blender_bone_names
from addon.inference.placement import focal_from_fov

BETA = np.array([0.8, -0.6, 0.4, -0.3, 0.5, -0.2, 0.3, 0.1, -0.4, 0.2])
MIRROR = np.array([-1.0, 1.0, 1.0])


def fk_capture(hand, frames=12, seed=0, fps=30.0):
    """A CaptureResult from known random poses, and its FK joints and skinned vertices (camera axes, metres).

    Local rotations within ±40° (palm bones rigid), any wrist orientation, the wrist ~0.5 m in front of the
    camera; a left hand is the right one mirrored as DESIGN.md says (x → −x; (w, x, y, z) → (w, x, −y, −z)).
    """
    rng = np.random.default_rng(seed)
    model = default_hand_model()
    axis = rng.normal(size=(frames, 21, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    local = rotations.from_axis_angle(axis * rng.uniform(0.0, np.radians(40.0), (frames, 21, 1)))
    local[:, 0] = rotations.normalize(rng.normal(size=(frames, 4)))
    local[:, list(PALM_BONES)] = rotations.identity_quat()
    quat = kinematics.local_to_global(local)
    root = rng.normal(scale=0.05, size=(frames, 3)) + np.array([0.0, 0.0, 0.5])
    vertices, joints = model.pose(quat, BETA, root)
    if hand == "left":
        quat, joints, vertices, root = rotations.mirror_x(quat), joints * MIRROR, vertices * MIRROR, root * MIRROR
        left_rest = model.rest_joints(BETA) * MIRROR
        assert np.allclose(kinematics.forward_kinematics(quat, left_rest, root), joints)
    result = CaptureResult(
        joints_uv=np.zeros((frames, 21, 2)),
        joints_xyz=kinematics.normalize_joints(joints),
        quat_global=quat,
        beta=BETA,
        confidence=np.ones((frames, 21)),
        frame_index=10 + 2 * np.arange(frames),
        fps=fps,
        image_size=(640, 480),
        hand=hand,
        root_cam=root,
        source="/takes/wave.npz",
    )
    return result, joints, vertices


def build(hand="right"):
    return build_hand_rig(bpy.context.scene.collection, default_hand_model(), BETA, hand)


def to_world(points):
    return np.asarray(points) @ bone_space.CAMERA_TO_BLENDER.T


def channelbags(action):
    return [bag for layer in action.layers for strip in layer.strips for bag in strip.channelbags]


def keys_of(action):
    """Every key of an action: ``{(data_path, index): (co, handles, interpolation)}`` via ``foreach_get``."""
    keys = {}
    for bag in channelbags(action):
        for fcurve in bag.fcurves:
            points = fcurve.keyframe_points
            arrays = []
            for name, size, dtype in (("co", 2, np.float32), ("handle_left", 2, np.float32), ("interpolation", 1, int)):
                values = np.empty(size * len(points), dtype=dtype)
                points.foreach_get(name, values)
                arrays.append(values)
            keys[(fcurve.data_path, fcurve.array_index)] = arrays
    return keys


def scene_state():
    """Names of what a capture could add, every key of every action, and the scene and rig settings it touches."""
    scene = bpy.context.scene
    kinds = ("actions", "objects", "collections", "meshes", "armatures", "cameras", "shape_keys")
    state = {kind: sorted(item.name for item in getattr(bpy.data, kind)) for kind in kinds}
    state["keys"] = {action.name: keys_of(action) for action in bpy.data.actions}
    state["fake_users"] = {action.name: action.use_fake_user for action in bpy.data.actions}
    state["scene"] = (scene.frame_start, scene.frame_end, scene.render.fps, scene.render.fps_base, scene.camera)
    state["assigned"] = {
        obj.name: (obj.animation_data.action, obj.animation_data.action_slot) if obj.animation_data else None
        for obj in bpy.data.objects
    }
    state["modes"] = {
        (obj.name, bone.name): bone.rotation_mode for obj in bpy.data.objects if obj.pose for bone in obj.pose.bones
    }
    return state


def assert_same_state(before, after):
    assert before.keys() == after.keys()
    for field in before:
        if field == "keys":
            assert before["keys"].keys() == after["keys"].keys()
            for action, curves in before["keys"].items():
                assert curves.keys() == after["keys"][action].keys(), action
                for curve, arrays in curves.items():
                    for old, new in zip(arrays, after["keys"][action][curve], strict=True):
                        assert np.array_equal(old, new), (action, curve)
        else:
            assert before[field] == after[field], field


def user_scene():
    """A user's work: an empty with a keyed location, and a hand rig with a keyed pose and a non-quaternion bone."""
    scene = bpy.context.scene
    empty = bpy.data.objects.new("Prop", None)
    scene.collection.objects.link(empty)
    for frame, x in ((1, 0.0), (12, 0.4), (30, -0.2)):
        empty.location = (x, 0.1, 0.2)
        empty.keyframe_insert("location", frame=frame)
    rig = build()
    bone = rig.pose.bones["index.02.R"]
    for frame, angle in ((1, 0.0), (20, 0.7)):
        bone.rotation_quaternion = rotations.from_axis_angle(np.array([angle, 0.0, 0.0]))
        bone.keyframe_insert("rotation_quaternion", frame=frame)
    rig.pose.bones["little.03.R"].rotation_mode = "XYZ"
    return empty, rig


@pytest.mark.parametrize("hand", ["right", "left"])
@pytest.mark.parametrize("root_motion", [False, True])
def test_evaluated_bones_and_mesh_follow_forward_kinematics(hand, root_motion):
    """THE convention test: pose-bone heads and tails in world space are the FK joints on every frame."""
    result, joints, vertices = fk_capture(hand)
    rig = build(hand)
    write_capture_action(rig, result, "take", frame_offset=3, root_motion=root_motion)
    if not root_motion:
        # The wrist stays at its rest position: the rest frame's origin at β.
        rest_wrist = default_hand_model().rest_joints(BETA)[0] * (MIRROR if hand == "left" else 1.0)
        shift = rest_wrist - result.root_cam[:, None, :]
        joints, vertices = joints + shift, vertices + shift
    world = np.array(rig.matrix_world)
    scene = bpy.context.scene
    (mesh_object,) = rig.children
    worst = 0.0
    for t, frame in enumerate(capture_frames(result, frame_offset=3)):
        scene.frame_set(int(frame))
        heads = np.array([world[:3, :3] @ bone.head + world[:3, 3] for bone in rig.pose.bones])
        tails = np.array([world[:3, :3] @ bone.tail + world[:3, 3] for bone in rig.pose.bones])
        expected = to_world(joints[t])
        worst = max(worst, np.max(np.abs(heads - expected[list(ARTICULATED_JOINTS)])))
        worst = max(worst, np.max(np.abs(tails - expected[ARTICULATED_TAIL])))
        if t in (0, len(result.frame_index) - 1):
            evaluated = mesh_object.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
            co = np.empty(3 * len(evaluated.vertices), dtype=np.float32)
            evaluated.vertices.foreach_get("co", co)
            mesh_world = co.reshape(-1, 3) @ np.array(mesh_object.matrix_world.to_3x3()).T
            mesh_world += np.array(mesh_object.matrix_world.translation)
            assert np.max(np.abs(mesh_world - to_world(vertices[t]))) < 1e-4
    assert frame == 3 + 2 * (len(result.frame_index) - 1)
    assert worst < 1e-4


def test_keys_read_back_as_written():
    result, _, _ = fk_capture("right", frames=20)
    rig = build()
    action = write_capture_action(rig, result, "wave", frame_offset=5, root_motion=True)
    assert rig.animation_data.action == action and rig.animation_data.action_slot == action.slots[0]
    assert action.slots[0].target_id_type == "OBJECT"
    (bag,) = channelbags(action)
    names = blender_bone_names("right")
    axes = rest_axes(rig, names)
    quats = bone_space.pose_quaternions(result.quat_global, axes)
    location = bone_space.pose_locations(result.root_cam, np.array(rig.data.bones[names[0]].head_local), axes[0])
    frames = capture_frames(result, frame_offset=5)
    assert np.array_equal(frames, 5 + 2 * np.arange(20))
    expected = {(rotation_path(n), i): quats[:, b, i] for b, n in enumerate(names) for i in range(4)}
    expected |= {(location_path(names[0]), i): location[:, i] for i in range(3)}
    assert len(bag.fcurves) == len(expected) == 67
    for (path, index), values in expected.items():
        fcurve = bag.fcurves.find(path, index=index)
        assert fcurve.group.name in names and fcurve.group.name in path
        co = np.empty(2 * len(frames), dtype=np.float32)
        fcurve.keyframe_points.foreach_get("co", co)
        assert np.array_equal(co[0::2], frames)
        assert np.max(np.abs(co[1::2] - values)) < 1e-6
        interpolation = np.empty(len(frames), dtype=int)
        fcurve.keyframe_points.foreach_get("interpolation", interpolation)
        assert np.all(interpolation == LINEAR)
    # Hemisphere continuity survives the round trip: consecutive keys of a bone never flip sign.
    assert np.all(np.sum(quats[1:] * quats[:-1], axis=-1) >= 0.0)


def test_a_variable_rate_capture_is_keyed_at_its_times():
    result, _, _ = fk_capture("right", frames=6, fps=20.0)
    times = np.array([0.0, 0.1, 0.2, 0.3, 0.325, 0.35])  # 10 fps, then 40 fps: 20 fps on average over 0.35 s
    result = dataclasses.replace(result, frame_time=times)
    frames = capture_frames(result, frame_offset=1)
    assert np.allclose(frames, [1.0, 3.0, 5.0, 7.0, 7.5, 8.0])
    rig = apply_capture(bpy.context.scene, result)
    (bag,) = channelbags(rig.animation_data.action)
    co = np.empty(2 * len(frames), dtype=np.float32)
    bag.fcurves[0].keyframe_points.foreach_get("co", co)
    assert np.allclose(co[0::2], frames) and (bpy.context.scene.frame_start, bpy.context.scene.frame_end) == (1, 8)


def test_existing_actions_and_keys_are_untouched():
    empty, rig = user_scene()
    user_action = rig.animation_data.action
    before = {action.name: keys_of(action) for action in bpy.data.actions}
    result, _, _ = fk_capture("right")
    first = write_capture_action(rig, result, "wave")
    second = apply_capture(bpy.context.scene, result, target=rig).animation_data.action
    assert first != second and first != user_action and second.name == "wave.001"
    for name, curves in before.items():
        after = keys_of(bpy.data.actions[name])
        assert after.keys() == curves.keys()
        for curve, arrays in curves.items():
            assert all(np.array_equal(a, b) for a, b in zip(arrays, after[curve], strict=True)), (name, curve)
    assert empty.animation_data.action.name in before
    # The replaced action lost its only user, so it is kept with a fake user rather than dropped on save.
    assert user_action.use_fake_user and user_action.users == 1


def test_apply_builds_a_rig_with_camera_range_and_rate():
    result, joints, _ = fk_capture("right", fps=29.97)
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = result.image_size  # a scene of the footage's shape
    rig = apply_capture(scene, result, root_motion=True)
    collection = bpy.data.collections["wave"]
    assert collection.name in scene.collection.children
    assert {obj.type for obj in collection.objects} == {"ARMATURE", "MESH", "CAMERA"}
    assert rig.name == "HandRig.R" and rig.animation_data.action.name == "wave"
    assert (scene.frame_start, scene.frame_end) == (1, 1 + 2 * (len(result.frame_index) - 1))
    assert scene.render.fps == 30 and np.isclose(scene.render.fps / scene.render.fps_base, 29.97)
    # The camera sees each joint where a pinhole with the capture's focal length puts it.
    camera = scene.camera
    assert camera is not None and camera.parent == rig
    width, height = result.image_size
    focal = focal_from_fov(result.image_size)
    scene.frame_set(scene.frame_start)
    for joint in joints[0]:
        view = world_to_camera_view(scene, camera, rig.matrix_world @ Vector(bone_space.to_armature(joint)))
        u, v = view.x * width - 0.5, (1.0 - view.y) * height - 0.5  # pixel centres at integers
        expected = focal * joint[:2] / joint[2] + [(width - 1) / 2.0, (height - 1) / 2.0]
        assert np.allclose((u, v), expected, atol=1e-2)


def test_failed_apply_leaves_the_scene_as_it_was(monkeypatch):
    _, rig = user_scene()
    scene = bpy.context.scene
    before = scene_state()
    result, _, _ = fk_capture("right")
    broken, _, _ = fk_capture("right")
    broken.quat_global[4, 7, 0] = np.nan  # after CaptureResult's own checks
    with pytest.raises(KeyframeError, match="non-finite"):
        apply_capture(scene, broken)
    assert_same_state(before, scene_state())

    def fail(*args):
        raise RuntimeError("forced failure after the keys were written")

    monkeypatch.setattr(apply, "_add_camera", fail)
    with pytest.raises(RuntimeError, match="forced failure"):
        apply_capture(scene, result, target=rig, root_motion=True)
    assert_same_state(before, scene_state())
    with pytest.raises(RuntimeError, match="forced failure"):
        apply_capture(scene, result, root_motion=True)
    assert_same_state(before, scene_state())


def test_writer_refuses_what_it_cannot_write():
    rig = build("right")
    left, _, _ = fk_capture("left")
    with pytest.raises(KeyframeError, match=r"lacks the left-hand bones hand\.L"):
        write_capture_action(rig, left, "take")
    right, _, _ = fk_capture("right")
    without_root = CaptureResult(**{**right.arrays(), "root_cam": None, "joint_names": right.joint_names})
    with pytest.raises(KeyframeError, match="needs root_cam"):
        write_capture_action(rig, without_root, "take", root_motion=True)
    assert len(bpy.data.actions) == 0 and rig.animation_data is None


def push_to_nla_and_tweak(rig, action):
    """The user editing ``action`` as an NLA strip of ``rig``: its ``animation_data.action`` is read-only then."""
    animation = rig.animation_data
    animation.nla_tracks.new().strips.new("take", 1, action)
    animation.action = None
    animation.use_tweak_mode = True


def test_a_target_in_nla_tweak_mode_is_refused_before_any_change():
    _, rig = user_scene()
    push_to_nla_and_tweak(rig, rig.animation_data.action)
    before = scene_state()
    result, _, _ = fk_capture("right")
    with pytest.raises(KeyframeError, match="HandRig: its NLA is in tweak mode"):
        apply_capture(bpy.context.scene, result, target=rig)
    assert_same_state(before, scene_state())
    with pytest.raises(KeyframeError, match="tweak mode"):
        write_capture_action(rig, result, "take")
    assert_same_state(before, scene_state())
    assert rig.animation_data.use_tweak_mode


def test_rollback_tries_every_step_when_one_fails_and_raises_the_first_failure():
    _, rig = user_scene()
    scene = bpy.context.scene
    before = scene_state()
    undo = apply._Undo.record(scene, [rig])
    result, _, _ = fk_capture("right")
    new = write_capture_action(rig, result, "wave")  # gives the user's action, now unassigned, a fake user
    scene.frame_start, scene.frame_end, scene.render.fps = 40, 50, 12
    # Tweak mode on a strip of the new action: setting the rig's action back, the first step, fails.
    push_to_nla_and_tweak(rig, new)
    try:
        with pytest.raises(AttributeError, match="read-only"):
            undo.restore()
        after = scene_state()
    finally:
        rig.animation_data.use_tweak_mode = False  # Blender crashes resetting a file in tweak mode on a removed action
    # The later steps ran: the new action is gone, the fake user and the scene's range and rate are back.
    assert "wave" not in bpy.data.actions and after["actions"] == before["actions"]
    assert after["fake_users"] == before["fake_users"] and after["scene"] == before["scene"]
    assert after["modes"] == before["modes"] and after["objects"] == before["objects"]


def test_frame_offsets_outside_a_scenes_range_are_refused_before_any_change():
    scene = bpy.context.scene
    user_scene()
    before = scene_state()
    result, _, _ = fk_capture("right")
    # Blender clamps scene.frame_start at 0 silently: −3 would have keyed −3 … 19 over a scene range 0 … 19.
    with pytest.raises(KeyframeError, match="frame offset -3: Blender's scene range cannot start before frame 0"):
        apply_capture(scene, result, frame_offset=-3)
    assert_same_state(before, scene_state())
    last = bpy.types.Scene.bl_rna.properties["frame_end"].hard_max
    with pytest.raises(KeyframeError, match=f"after Blender's last \\({last}\\)"):
        apply_capture(scene, result, frame_offset=last - 2 * (result.num_frames - 1) + 1)
    assert_same_state(before, scene_state())
    rig = apply_capture(scene, result, frame_offset=0)
    span = 2 * (result.num_frames - 1)
    assert (scene.frame_start, scene.frame_end) == (0, span)
    assert tuple(rig.animation_data.action.frame_range) == (0.0, float(span))


@pytest.mark.parametrize("mode", ["POSE", "EDIT"])
def test_apply_leaves_the_users_mode_and_active_object_as_they_were(mode):
    scene = bpy.context.scene
    view_layer = bpy.context.view_layer
    _, rig = user_scene()
    rig.select_set(True)
    view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode=mode)
    if mode == "EDIT":
        rig.data.edit_bones.new("prop").tail = (0.0, 0.0, 0.1)  # an edit of the user's, not yet written to bones
    user_mode = bpy.context.mode
    result, _, _ = fk_capture("right")
    new_rig = apply_capture(scene, result)
    assert new_rig != rig and (bpy.context.mode, view_layer.objects.active) == (user_mode, rig)
    broken, _, _ = fk_capture("right")
    broken.quat_global[2, 3, 0] = np.nan
    with pytest.raises(KeyframeError, match="non-finite"):
        apply_capture(scene, broken)
    assert (bpy.context.mode, view_layer.objects.active) == (user_mode, rig)
    bpy.ops.object.mode_set(mode="OBJECT")
    assert len(rig.data.bones) == 16 + (mode == "EDIT") and rig.mode == "OBJECT"
