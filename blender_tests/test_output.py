"""Headless output read back in real Blender: ``.blend`` reopens with the Action, ``.fbx`` and ``.bvh`` re-import
with every frame keyed and the bones where FK puts them; files appear whole or not at all; the command lines."""

import logging

import bpy
import numpy as np
import pytest

from addon import cli
from addon.blender import output, written
from addon.blender.keyframes import KeyframeError, capture_frames, rest_axes, rotation_path
from addon.blender.output import OutputError, check_output_path, main, save_capture_output
from addon.core import bone_space, kinematics, rotations
from addon.core.assets import SAMPLE_TRUTH, asset_path
from addon.core.capture_result import CaptureResult
from addon.core.hand_model import default_hand_model
from addon.core.skeleton import ARTICULATED_JOINTS, PALM_BONES, blender_bone_names
from tests.media import synthetic_frames, write_image_folder

FRAMES = 15


@pytest.fixture
def capture():
    """A right-hand capture of known poses (local turns within ±40°, rigid palm) and its FK joints, camera axes."""
    rng = np.random.default_rng(7)
    model = default_hand_model()
    beta = np.linspace(-0.5, 0.5, 10)
    local = rotations.from_axis_angle(rng.uniform(-0.4, 0.4, (FRAMES, 21, 3)))
    local[:, list(PALM_BONES)] = rotations.identity_quat()
    quat = kinematics.local_to_global(local)
    root = rng.normal(scale=0.05, size=(FRAMES, 3)) + np.array([0.0, 0.0, 0.5])
    joints = kinematics.forward_kinematics(quat, model.rest_joints(beta), root)
    result = CaptureResult(
        joints_uv=np.zeros((FRAMES, 21, 2)),
        joints_xyz=kinematics.normalize_joints(joints),
        quat_global=quat,
        beta=beta,
        confidence=np.ones((FRAMES, 21)),
        frame_index=np.arange(FRAMES),
        fps=24.0,
        image_size=(320, 240),
        hand="right",
        root_cam=root,
        source="/takes/grab.npz",
    )
    return result, joints


def curves(action):
    return [
        fcurve
        for layer in action.layers
        for strip in layer.strips
        for bag in strip.channelbags
        for fcurve in bag.fcurves
    ]


def world_heads(rig):
    world = np.array(rig.matrix_world)
    return {bone.name: world[:3, :3] @ bone.head + world[:3, 3] for bone in rig.pose.bones}


def assert_bones_follow(rig, joints, tolerance):
    """Each frame's evaluated bone heads, in world space, against the FK joints through the rig's axes."""
    scene = bpy.context.scene
    worst = 0.0
    for t in range(FRAMES):
        scene.frame_set(scene.frame_start + t)
        heads = world_heads(rig)
        expected = joints[t] @ bone_space.CAMERA_TO_BLENDER.T
        for name, joint in zip(blender_bone_names("right"), ARTICULATED_JOINTS, strict=True):
            worst = max(worst, np.max(np.abs(heads[name] - expected[joint])))
    assert worst < tolerance


def no_leftovers(folder):
    return [path.name for path in folder.iterdir() if path.name.startswith(".")] == []


def test_blend_reopens_with_the_action(tmp_path, capture):
    result, joints = capture
    path = save_capture_output(result, tmp_path / "grab.blend", root_motion=True)
    assert path.is_file() and no_leftovers(tmp_path)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    rig = bpy.data.objects["HandRig.R"]
    assert bpy.context.view_layer.objects.active == rig and rig.select_get()
    render = bpy.context.scene.render
    assert (render.resolution_x, render.resolution_y) == result.image_size  # the file's scene is the capture's
    action = rig.animation_data.action
    assert action.name == "grab" and rig.animation_data.action_slot is not None
    assert len(curves(action)) == 16 * 4 + 3
    names = blender_bone_names("right")
    expected = bone_space.pose_quaternions(result.quat_global, rest_axes(rig, names))
    frames = capture_frames(result)
    for fcurve in curves(action):
        co = np.empty(2 * FRAMES, dtype=np.float32)
        fcurve.keyframe_points.foreach_get("co", co)
        assert np.array_equal(co[0::2], frames)
        if fcurve.data_path.endswith("rotation_quaternion"):
            bone = names.index(fcurve.group.name)
            assert fcurve.data_path == rotation_path(names[bone])
            assert np.max(np.abs(co[1::2] - expected[:, bone, fcurve.array_index])) < 1e-6
    assert bpy.context.scene.camera is not None
    assert_bones_follow(rig, joints, 1e-4)


def test_fbx_reimports_with_every_frame_keyed(tmp_path, capture):
    result, joints = capture
    path = save_capture_output(result, tmp_path / "grab.fbx", root_motion=True)
    assert no_leftovers(tmp_path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    # Blender's FBX importer shifts keys by anim_offset (1 frame by default); the file holds frame 1 at time 1.
    assert bpy.ops.import_scene.fbx(filepath=str(path), anim_offset=0.0) == {"FINISHED"}
    (rig,) = [obj for obj in bpy.data.objects if obj.type == "ARMATURE"]
    assert [bone.name for bone in rig.data.bones] == list(blender_bone_names("right"))
    (mesh_object,) = [obj for obj in bpy.data.objects if obj.type == "MESH"]
    assert len(mesh_object.data.shape_keys.key_blocks) == 11
    action = rig.animation_data.action
    rotation_curves = [fcurve for fcurve in curves(action) if fcurve.data_path.endswith("rotation_quaternion")]
    assert len(rotation_curves) == 16 * 4
    assert {len(fcurve.keyframe_points) for fcurve in curves(action)} == {FRAMES}
    assert_bones_follow(rig, joints, 1e-4)


def test_bvh_reimports_with_the_frame_count(tmp_path, capture):
    result, joints = capture
    path = save_capture_output(result, tmp_path / "grab.bvh", root_motion=True)
    assert f"Frames: {FRAMES}\n" in path.read_text()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.import_anim.bvh(filepath=str(path), update_scene_duration=True) == {"FINISHED"}
    (rig,) = bpy.data.objects
    assert [bone.name for bone in rig.data.bones] == list(blender_bone_names("right"))
    assert {len(fcurve.keyframe_points) for fcurve in curves(rig.animation_data.action)} == {FRAMES}
    # BVH holds armature axes (Y up); Blender's importer turns Y-up files into its Z-up world, as the rig did.
    assert_bones_follow(rig, joints, 1e-4)


def test_output_is_whole_or_absent(tmp_path, capture):
    result, _ = capture
    target = tmp_path / "grab.fbx"
    target.write_bytes(b"an older export")
    broken = CaptureResult(
        **{**result.arrays(), "quat_global": result.quat_global.copy(), "joint_names": result.joint_names}
    )
    broken.quat_global[3, 4, 0] = np.nan
    with pytest.raises(Exception, match="non-finite"):
        save_capture_output(broken, target)
    assert target.read_bytes() == b"an older export" and no_leftovers(tmp_path)
    with pytest.raises(OutputError, match="Blender output is one of"):
        save_capture_output(result, tmp_path / "grab.obj")
    with pytest.raises(OutputError, match="does not exist"):
        save_capture_output(result, tmp_path / "missing" / "grab.blend")
    save_capture_output(result, target)
    assert target.read_bytes()[:18] == b"Kaydara FBX Binary" and no_leftovers(tmp_path)


def test_paths_that_cannot_take_output_are_refused_before_any_work(tmp_path, capture):
    result, _ = capture
    folder = tmp_path / "grab.fbx"
    folder.mkdir()
    a_file = tmp_path / "notes.txt"
    a_file.write_text("not a folder")
    assert check_output_path(tmp_path / "grab.bvh") == tmp_path / "grab.bvh"
    refusals = [
        (folder, "grab.fbx is a folder"),
        (a_file / "grab.blend", "notes.txt is not a folder"),
        (tmp_path / "missing" / "grab.bvh", "folder .*missing does not exist"),
        (tmp_path / "grab.obj", "Blender output is one of .blend, .fbx, .bvh"),
    ]
    for path, message in refusals:
        with pytest.raises(OutputError, match=message):
            check_output_path(path)
        bpy.ops.wm.read_factory_settings(use_empty=True)
        with pytest.raises(OutputError, match=message):
            save_capture_output(result, path)
        assert not bpy.data.objects  # refused before the scene was built
    assert folder.is_dir() and not any(folder.iterdir()) and no_leftovers(tmp_path)


def test_a_failed_write_is_an_output_error_naming_the_file(tmp_path, capture, monkeypatch):
    result, _ = capture
    target = tmp_path / "grab.bvh"
    export_bvh = output.export_bvh

    def export_then_a_folder_appears(rig, temporary):
        export_bvh(rig, temporary)
        target.mkdir()  # after the checks, before the rename: os.replace cannot put a file over a folder

    monkeypatch.setattr(output, "export_bvh", export_then_a_folder_appears)
    with pytest.raises(OutputError, match=r"grab\.bvh: could not write \(Is a directory\)"):
        save_capture_output(result, target)
    assert target.is_dir() and no_leftovers(tmp_path)


def test_negative_frame_offsets_are_refused(tmp_path, capture, caplog):
    result, _ = capture
    path = tmp_path / "grab.bvh"
    # Blender clamps scene.frame_start at 0 silently: −5 would have baked 10 of the 15 frames.
    with pytest.raises(KeyframeError, match="frame offset -5: Blender's scene range cannot start before frame 0"):
        save_capture_output(result, path, frame_offset=-5)
    npz = result.save(tmp_path / "grab.npz")
    assert main([str(npz), str(path), "--frame-offset=-5"]) == 1
    assert "frame offset -5" in caplog.text and not path.exists()
    assert main([str(npz), str(path), "--frame-offset=0"]) == 0
    assert f"Frames: {FRAMES}\n" in path.read_text()
    assert (bpy.context.scene.frame_start, bpy.context.scene.frame_end) == (0, FRAMES - 1)


def test_module_entry_point(tmp_path, capture, caplog):
    result, _ = capture
    npz = result.save(tmp_path / "grab.npz")
    assert main([str(npz), str(tmp_path / "grab.bvh"), "--frame-offset", "10"]) == 0
    assert "Frames: 15\n" in (tmp_path / "grab.bvh").read_text()
    assert main([str(tmp_path / "absent.npz"), str(tmp_path / "grab.blend")]) == 1
    assert "absent.npz: no such capture file" in caplog.text
    assert not (tmp_path / "grab.blend").exists()


def test_module_entry_point_reduces_keys_within_its_tolerance(tmp_path, caplog):
    caplog.set_level(logging.INFO)
    truth = CaptureResult.load(asset_path(SAMPLE_TRUTH))  # the sample's smooth ground-truth motion
    npz = truth.save(tmp_path / "truth.npz")
    with pytest.raises(SystemExit):  # argparse's error: a tolerance must be above 0
        main([str(npz), str(tmp_path / "bad.blend"), "--reduce-keys", "--rotation-tolerance", "0"])
    assert not (tmp_path / "bad.blend").exists()
    assert main([str(npz), str(tmp_path / "truth.blend"), "--reduce-keys", "--rotation-tolerance", "1"]) == 0
    assert "keys" in caplog.text and "the largest deviation" in caplog.text
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "truth.blend"))
    (action,) = bpy.data.actions
    counts = [len(fcurve.keyframe_points) for fcurve in curves(action)]
    assert max(counts) < truth.num_frames / 2
    assert {point.interpolation for fcurve in curves(action) for point in fcurve.keyframe_points} == {"BEZIER"}


def test_capture_command_writes_a_blend(tmp_path):
    folder = write_image_folder(tmp_path / "shots", synthetic_frames(3, size=(64, 48)))
    out = tmp_path / "take.blend"
    assert cli.main(["capture", str(folder), "-o", str(out), "--crop", "full", "--threads", "2"]) == 0
    assert no_leftovers(tmp_path)
    bpy.ops.wm.open_mainfile(filepath=str(out))
    (action,) = bpy.data.actions
    assert action.name == "shots" and {len(fcurve.keyframe_points) for fcurve in curves(action)} == {3}


@pytest.mark.parametrize("suffix", [".blend", ".fbx", ".bvh"])
def test_a_file_cut_short_is_seen_as_such(tmp_path, capture, suffix):
    # Blender's .blend writer can return FINISHED on a full disk; the output checks each file's ending first.
    result, _ = capture
    path = save_capture_output(result, tmp_path / f"grab{suffix}")
    data = path.read_bytes()
    assert written.is_whole(path)
    for keep in (0.5, 0.9, 0.99):
        cut = tmp_path / f"cut{suffix}"
        cut.write_bytes(data[: int(len(data) * keep)])
        assert not written.is_whole(cut), keep
