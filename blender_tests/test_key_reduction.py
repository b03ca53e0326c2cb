"""Reduced keys in real Blender: the sample's capture written as Bézier keys evaluates within the tolerances on every
frame, frames without a hand are bridged (no keys, the Action's list, a timeline marker each), and a new rig stands at
the 3D cursor with its camera made the scene's."""

import dataclasses
import math

import bpy
import numpy as np
import pytest
from mathutils import Vector

from addon.blender import apply
from addon.blender.apply import apply_capture
from addon.blender.keyframes import ALIGNED, BEZIER, LOST_PROPERTY, capture_frames, rest_axes
from addon.core import bone_space
from addon.core.assets import SAMPLE_CLIP, asset_path
from addon.core.key_plan import KeySettings, lost_frames
from addon.core.key_reduction import rotation_deviation
from addon.core.skeleton import blender_bone_names
from addon.inference.pipeline import CaptureSettings, run_capture
from blender_tests.test_keyframes import assert_same_state, channelbags, fk_capture, scene_state

TOLERANCES = KeySettings(reduce=True, rotation_tolerance=math.radians(0.5), location_tolerance=0.001)
FLOAT32_SLACK = 1e-5
"""Blender stores keys and evaluates its curves in float32: radians or metres beyond the tolerance it may add."""


@pytest.fixture(scope="module")
def sample_capture():
    """The bundled sample, captured with the default settings (the crop alone)."""
    return run_capture(CaptureSettings(input=asset_path(SAMPLE_CLIP), crop_views=1), report=lambda *_: None)


def evaluated_pose(rig, scene, frames):
    """``(T, 16, 4)`` pose quaternions and ``(T, 3)`` hand location Blender evaluates on ``frames``."""
    bones = [rig.pose.bones[name] for name in blender_bone_names("right")]
    quats, locations = [], []
    for frame in frames:
        scene.frame_set(int(frame))
        quats.append([np.array(bone.rotation_quaternion) for bone in bones])
        locations.append(np.array(bones[0].location))
    return np.array(quats), np.array(locations)


def test_reduced_keys_of_the_sample_evaluate_within_the_tolerances_on_every_frame(sample_capture):
    scene = bpy.context.scene
    reports = []
    rig = apply_capture(scene, sample_capture, root_motion=True, keys=TOLERANCES, report=lambda *r: reports.append(r))
    names = blender_bone_names("right")
    axes = rest_axes(rig, names)
    sampled = bone_space.pose_quaternions(sample_capture.quat_global, axes)
    head = np.array(rig.data.bones[names[0]].head_local)
    sampled_location = bone_space.pose_locations(sample_capture.root_cam, head, axes[0])
    frames = capture_frames(sample_capture)
    quats, locations = evaluated_pose(rig, scene, frames)

    seen = ~lost_frames(sample_capture.confidence)
    angles = np.stack([rotation_deviation(sampled[seen, b], quats[seen, b]) for b in range(len(names))], axis=1)
    offsets = np.linalg.norm(locations[seen] - sampled_location[seen], axis=-1)
    assert angles.max() <= TOLERANCES.rotation_tolerance + FLOAT32_SLACK
    assert offsets.max() <= TOLERANCES.location_tolerance + FLOAT32_SLACK

    action = rig.animation_data.action
    curves = [fcurve for bag in channelbags(action) for fcurve in bag.fcurves]
    keys = sum(len(fcurve.keyframe_points) for fcurve in curves)
    # Issue 39's bound: at most a fifth of a key per frame on every curve (16.4 % when written).
    assert len(curves) == 67 and keys <= 0.2 * 67 * len(frames)
    for fcurve in curves:
        points = fcurve.keyframe_points
        kinds = np.empty(len(points), dtype=int)
        for field, expected in (
            ("interpolation", BEZIER),
            ("handle_left_type", ALIGNED),
            ("handle_right_type", ALIGNED),
        ):
            points.foreach_get(field, kinds)
            assert np.all(kinds == expected), (fcurve.data_path, field)
    # The report says what was kept and how close it came.
    (level, line), *_ = [report for report in reports if "keys" in report[1]]
    assert level == "INFO" and f"{keys} of {67 * len(frames)} keys" in line and "largest deviation" in line


def test_frames_without_a_hand_are_bridged_and_marked(sample_capture):
    scene = bpy.context.scene
    # Two stretches (frames 40-43 and 60) are made unsure here, as a capture leaves frames where DetNet finds no hand
    # (confidence below the tracker's 0.3), and every other frame sure (the shipped int8 DetNet is unsure of 3 of the
    # sample's frames on its own, the float one of none).
    confidence = np.maximum(sample_capture.confidence, 0.5)
    confidence[[40, 41, 42, 43, 60]] = 0.05
    sample_capture = dataclasses.replace(sample_capture, confidence=confidence)
    lost = lost_frames(sample_capture.confidence)
    assert lost.sum() == 5
    rig = apply_capture(scene, sample_capture, keys=KeySettings())
    action = rig.animation_data.action
    frames = capture_frames(sample_capture)
    keyed = set()
    for fcurve in (fcurve for bag in channelbags(action) for fcurve in bag.fcurves):
        co = np.empty(2 * len(fcurve.keyframe_points), dtype=np.float32)
        fcurve.keyframe_points.foreach_get("co", co)
        keyed |= set(co[0::2].astype(int).tolist())
    assert keyed == set(frames[~lost].astype(int).tolist())
    bounds = list(action[LOST_PROPERTY])
    stretches = list(zip(bounds[0::2], bounds[1::2], strict=True))
    assert sum(last - first + 1 for first, last in stretches) == lost.sum()
    markers = sorted((marker.frame, marker.name) for marker in scene.timeline_markers)
    assert markers == [
        (first, f"no hand {first}" if first == last else f"no hand {first}-{last}") for first, last in stretches
    ]
    # A bridged frame is where the neighbouring keys put it, not where DetNet did.
    names = blender_bone_names("right")
    sampled = bone_space.pose_quaternions(sample_capture.quat_global, rest_axes(rig, names))
    quats, _ = evaluated_pose(rig, scene, frames)
    first, last = (int(np.flatnonzero(frames == bound)[0]) for bound in stretches[0])
    before, after = first - 1, last + 1
    for index in range(first, last + 1):
        fraction = (index - before) / (after - before)
        bridge = sampled[before] * (1.0 - fraction) + sampled[after] * fraction
        assert np.allclose(quats[index], bridge, atol=1e-5)


def test_a_failed_apply_takes_its_markers_with_it(sample_capture, monkeypatch):
    scene = bpy.context.scene
    scene.timeline_markers.new("user's", frame=7)
    before = scene_state()
    markers = [(marker.name, marker.frame) for marker in scene.timeline_markers]

    def fail(*args):
        raise RuntimeError("forced failure after the markers were added")

    monkeypatch.setattr(apply, "_add_camera", fail)
    with pytest.raises(RuntimeError, match="forced failure"):
        apply_capture(scene, sample_capture, root_motion=True)
    assert_same_state(before, scene_state())
    assert [(marker.name, marker.frame) for marker in scene.timeline_markers] == markers


@pytest.mark.parametrize("root_motion", [False, True])
def test_a_new_rig_has_its_wrist_where_it_is_put_on_the_first_frame(root_motion):
    scene = bpy.context.scene
    scene.cursor.location = (1.5, -2.0, 0.75)
    result, _, _ = fk_capture("right")
    rig = apply_capture(scene, result, root_motion=root_motion, wrist_at=tuple(scene.cursor.location))
    scene.frame_set(scene.frame_start)
    wrist = rig.matrix_world @ rig.pose.bones["hand.R"].head
    assert np.allclose(wrist, scene.cursor.location, atol=1e-5)
    assert rig.name == "HandRig.R" and rig.users_collection[0].name == "wave"


def test_root_motion_makes_its_camera_the_scenes_and_keeps_the_render_size():
    scene = bpy.context.scene
    users_camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(users_camera)
    scene.camera = users_camera
    scene.render.resolution_x, scene.render.resolution_y = 1920, 1080
    result, _, _ = fk_capture("right")
    rig = apply_capture(scene, result, root_motion=True)
    assert scene.camera.name == "HandRig.R_camera" and scene.camera.parent == rig
    assert (scene.render.resolution_x, scene.render.resolution_y) == (1920, 1080)
    # The footage (640 × 480) is wider than tall: the camera's angle spans its width.
    assert scene.camera.data.sensor_fit == "HORIZONTAL"
    assert Vector(users_camera.location).length == 0.0 and users_camera.name in scene.objects
