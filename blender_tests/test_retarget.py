"""Retargeting in real Blender: a capture on our rig baked onto a Rigify human metarig, a generated Rigify rig, a
Mixamo-named and an Unreal-named rig (rest rolls, proportions and finger curl unlike ours): each mapped bone points
where ours does on every frame, the user's actions and other bones are untouched, detection finds each rig's preset,
and the rigs and states that cannot take a capture are refused before anything is created."""

from __future__ import annotations

from collections.abc import Iterator

import bpy
import numpy as np
import pytest

from addon.blender import retarget
from addon.blender.keyframes import write_capture_action
from addon.blender.retarget import detect_bone_map, load_bone_map, retarget_capture, save_bone_map
from addon.blender.rig import build_hand_rig
from addon.core import kinematics, rotations
from addon.core.capture_result import CaptureResult
from addon.core.hand_model import default_hand_model
from addon.core.retarget import BoneMap, RetargetError
from addon.core.skeleton import FINGERS, PALM_BONES, blender_bone_names

BETA = np.array([0.5, -0.4, 0.3, -0.2, 0.4, -0.1, 0.2, 0.1, -0.3, 0.2])
FRAMES = 8
SIDE_SIGN = {"right": -1.0, "left": 1.0}
"""A character faces −Y, so its left hand is on +X."""


def fk_capture(hand: str, seed: int = 0) -> CaptureResult:
    """Random known poses: local turns within ±50° (palm rigid), any wrist orientation; a left hand mirrored."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(FRAMES, 21, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    local = rotations.from_axis_angle(axis * rng.uniform(0.0, np.radians(50.0), (FRAMES, 21, 1)))
    local[:, 0] = rotations.normalize(rng.normal(size=(FRAMES, 4)))
    local[:, list(PALM_BONES)] = rotations.identity_quat()
    quat = kinematics.local_to_global(local)
    _, joints = default_hand_model().pose(quat, BETA, np.array([0.0, 0.0, 0.5]))
    if hand == "left":
        quat, joints = rotations.mirror_x(quat), joints * np.array([-1.0, 1.0, 1.0])
    return CaptureResult(
        joints_uv=np.zeros((FRAMES, 21, 2)),
        joints_xyz=kinematics.normalize_joints(joints),
        quat_global=quat,
        beta=BETA,
        confidence=np.ones((FRAMES, 21)),
        frame_index=np.arange(FRAMES),
        fps=30.0,
        image_size=(640, 480),
        hand=hand,
        source="/takes/grab.npz",
    )


def captured_rig(hand: str) -> bpy.types.Object:
    rig = build_hand_rig(bpy.context.scene.collection, default_hand_model(), BETA, hand)
    write_capture_action(rig, fk_capture(hand), "grab")
    return rig


MIXAMO = {
    "body": ("mixamorig:Hips", "mixamorig:Spine", "mixamorig:Head"),
    "arm": lambda s: [f"mixamorig:{s.title()}{part}" for part in ("Shoulder", "Arm", "ForeArm", "Hand")],
    "metacarpal": None,
    "finger": lambda s, finger, k: f"mixamorig:{s.title()}Hand{finger.title().replace('Little', 'Pinky')}{k}",
}
UNREAL = {
    "body": ("pelvis", "spine_01", "head"),
    "arm": lambda s: [f"{part}_{s[0]}" for part in ("clavicle", "upperarm", "lowerarm", "hand")],
    "metacarpal": lambda s, finger: f"{finger.replace('little', 'pinky')}_metacarpal_{s[0]}",
    "finger": lambda s, finger, k: f"{finger.replace('little', 'pinky')}_{k:02d}_{s[0]}",
}


def build_named_rig(naming: dict, seed: int, scale: float, rotation: tuple[float, float, float]) -> bpy.types.Object:
    """A T-posed body with two arms and hands named after ``naming``: random bone rolls, finger lengths scaled
    0.7–1.4× and curled 5–25° per joint at rest; the object turned by ``rotation`` and scaled by ``scale`` with its
    bones ``1/scale`` as long (as an FBX import in centimetres comes in)."""
    rng = np.random.default_rng(seed)
    armature = bpy.data.armatures.new("Body")
    rig = bpy.data.objects.new(naming["body"][0].split(":")[-1] + "_rig", armature)
    bpy.context.scene.collection.objects.link(rig)
    rig.rotation_euler, rig.scale, rig.location = rotation, (scale,) * 3, (0.3, -1.0, 0.2)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    bones = armature.edit_bones

    def bone(name, head, tail, parent=None):
        edit = bones.new(name)
        edit.head, edit.tail = (np.asarray(head) / scale).tolist(), (np.asarray(tail) / scale).tolist()
        edit.roll = rng.uniform(-np.pi, np.pi)
        edit.parent = parent
        return edit

    hips = bone(naming["body"][0], (0, 0, 1.0), (0, 0, 1.1))
    spine = bone(naming["body"][1], (0, 0, 1.1), (0, 0, 1.4), hips)
    bone(naming["body"][2], (0, 0, 1.5), (0, 0, 1.7), spine)
    for side in ("right", "left"):
        x = SIDE_SIGN[side]
        parent = spine
        for name, (a, b) in zip(
            naming["arm"](side), ((0.05, 0.15), (0.15, 0.4), (0.4, 0.65), (0.65, 0.73)), strict=True
        ):
            parent = bone(name, (x * a, 0, 1.4), (x * b, 0, 1.4), parent)
        hand = parent
        for number, finger in enumerate(FINGERS):
            spread = (number - 2.5) * 0.02
            head = np.array([x * 0.7, spread, 1.4]) if finger == "thumb" else np.array([x * 0.73, spread, 1.4])
            direction = np.array([x * 0.6, -0.7, -0.4]) if finger == "thumb" else np.array([x, 0.0, 0.0])
            attach = hand
            if naming["metacarpal"] is not None and finger != "thumb":
                attach = bone(naming["metacarpal"](side, finger), head - [x * 0.06, 0, 0], head, hand)
            for k in (1, 2, 3):
                curl = np.radians(rng.uniform(5.0, 25.0))
                direction = direction * np.cos(curl) + np.array([0.0, 0.0, -np.linalg.norm(direction)]) * np.sin(curl)
                direction /= np.linalg.norm(direction)
                tail = head + direction * 0.03 * rng.uniform(0.7, 1.4)
                attach = bone(naming["finger"](side, finger, k), head, tail, attach)
                attach.use_connect = k > 1
                head = tail
    bpy.ops.object.mode_set(mode="OBJECT")
    return rig


def rigify_metarig() -> bpy.types.Object:
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    rig = bpy.context.active_object
    rig.location, rig.rotation_euler, rig.scale = (-0.4, 0.8, 0.0), (0.1, -0.2, 0.9), (1.3, 1.3, 1.3)
    return rig


def key_user_action(rig: bpy.types.Object, bone_names: list[str]) -> bpy.types.Action:
    """The user's own animation: each bone turned a little over the frames, keyed the ordinary way."""
    for name in bone_names:
        pose_bone = rig.pose.bones[name]
        pose_bone.rotation_mode = "XYZ"
        for frame, angle in ((1, 0.0), (FRAMES, 0.4)):
            pose_bone.rotation_euler = (angle, 0.5 * angle, 0.0)
            pose_bone.keyframe_insert("rotation_euler", frame=frame)
    return rig.animation_data.action


def keys_of(action: bpy.types.Action) -> dict:
    keys = {}
    for layer in action.layers:
        for strip in layer.strips:
            for bag in strip.channelbags:
                for fcurve in bag.fcurves:
                    co = np.empty(2 * len(fcurve.keyframe_points), dtype=np.float32)
                    fcurve.keyframe_points.foreach_get("co", co)
                    keys[(fcurve.data_path, fcurve.array_index)] = co
    return keys


def directions(rig: bpy.types.Object, names) -> np.ndarray:
    """(N, 3) unit world-space direction (tail − head) of the named pose bones, as evaluated."""
    world = np.array(rig.matrix_world.to_3x3())
    vectors = np.array([world @ (rig.pose.bones[name].tail - rig.pose.bones[name].head) for name in names], dtype=float)
    return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)


def worst_angle(source, target, pairs) -> float:
    """Largest angle (degrees) between mapped bones' directions over the capture's frames."""
    worst = 0.0
    for frame in range(1, FRAMES + 1):
        bpy.context.scene.frame_set(frame)
        ours, theirs = directions(source, pairs.keys()), directions(target, pairs.values())
        angles = np.arctan2(np.linalg.norm(np.cross(ours, theirs), axis=-1), np.sum(ours * theirs, axis=-1))
        worst = max(worst, float(np.degrees(angles.max())))
    return worst


CASES = {
    "rigify_metarig": (rigify_metarig, "left", ["spine", "upper_arm.L", "palm.01.L"], False),
    "mixamo": (lambda: build_named_rig(MIXAMO, 1, 0.01, (np.pi / 2, 0.0, 0.0)), "right",
               ["mixamorig:Spine", "mixamorig:RightArm"], True),
    "unreal": (lambda: build_named_rig(UNREAL, 2, 1.0, (0.0, 0.0, np.pi / 2)), "left",
               ["spine_01", "index_metacarpal_l", "index_01_l"], False),
}  # fmt: skip


@pytest.mark.parametrize("preset", list(CASES))
def test_target_bones_follow_the_capture_and_the_users_work_is_untouched(preset):
    build_target, hand, user_bones, push_to_nla = CASES[preset]
    target = build_target()
    user_action = key_user_action(target, user_bones)
    before = keys_of(user_action)
    source = captured_rig(hand)
    bone_map = detect_bone_map(target)
    assert bone_map.name == preset
    pairs = bone_map.for_hand(hand)
    assert len(pairs) == 16
    others = {bone.name: bone.rotation_mode for bone in target.pose.bones if bone.name not in pairs.values()}
    channels = {name: tuple(target.pose.bones[name].matrix_basis.col[0]) for name in others}

    action = retarget_capture(source, target, push_to_nla=push_to_nla)

    assert {path for path, _ in keys_of(action)} == {
        f'pose.bones["{name}"].rotation_quaternion' for name in pairs.values()
    }
    assert worst_angle(source, target, pairs) < 2.0
    assert keys_of(user_action).keys() == before.keys()
    assert all(np.array_equal(keys_of(user_action)[curve], co) for curve, co in before.items())
    assert {name: target.pose.bones[name].rotation_mode for name in others} == others
    if push_to_nla:
        assert target.animation_data.action == user_action
        assert [strip.action for track in target.animation_data.nla_tracks for strip in track.strips] == [action]
    else:
        assert target.animation_data.action == action and user_action.use_fake_user
        bpy.context.scene.frame_set(1)
        assert {name: tuple(target.pose.bones[name].matrix_basis.col[0]) for name in others} == channels


def test_fingers_only_keeps_the_target_hand_and_gives_the_same_finger_keys():
    target = rigify_metarig()
    source = captured_rig("right")
    whole = keys_of(retarget_capture(source, target, action_name="whole"))
    fingers = keys_of(retarget_capture(source, target, include_wrist=False, action_name="fingers"))
    hand_curves = {curve for curve in whole if curve[0] == 'pose.bones["hand.R"].rotation_quaternion'}
    assert len(hand_curves) == 4 and fingers.keys() == whole.keys() - hand_curves
    assert all(np.max(np.abs(fingers[curve] - whole[curve])) < 1e-6 for curve in fingers)


def test_custom_maps_round_trip_and_unmapped_rigs_get_a_clear_message(tmp_path):
    target = build_named_rig(UNREAL, 3, 1.0, (0.0, 0.0, 0.0))
    for bone in target.data.bones:
        bone.name = "Robot_" + bone.name
    source = captured_rig("left")
    with pytest.raises(RetargetError, match=r"^pelvis_rig: no bone map fits its \d+ bones .*J_Bip_L_Index1"):
        retarget_capture(source, target)
    custom = BoneMap(
        "robot", "Robot", {ours: f"Robot_index_0{k}_l" for k, ours in enumerate(blender_bone_names("left")[5:8], 1)}
    )
    path = save_bone_map(custom, tmp_path / "robot.json")
    assert load_bone_map(path) == custom and load_bone_map("unreal").name == "unreal"
    action = retarget_capture(source, target, bone_map=load_bone_map(path))
    assert {path for path, _ in keys_of(action)} == {
        f'pose.bones["Robot_index_0{k}_l"].rotation_quaternion' for k in (1, 2, 3)
    }
    assert worst_angle(source, target, load_bone_map(path).for_hand("left")) < 2.0
    with pytest.raises(RetargetError, match=r"lacks the bones hand_l, thumb_01_l, thumb_02_l"):
        retarget_capture(source, target, bone_map="unreal")


def test_operators_detect_save_load_and_retarget(tmp_path):
    from addon.ui import retarget_ui

    retarget_ui.register()
    try:
        target = build_named_rig(MIXAMO, 4, 0.01, (np.pi / 2, 0.0, 0.0))
        source = captured_rig("right")
        settings = bpy.context.scene.handmocap_retarget
        settings.target_rig = target
        assert bpy.ops.handmocap.retarget_detect() == {"FINISHED"}
        assert len(settings.pairs) == 32 and settings.map_name == "mixamo"
        path = str(tmp_path / "mine.json")
        assert bpy.ops.handmocap.retarget_map_save(filepath=path) == {"FINISHED"}
        settings.pairs.clear()
        assert bpy.ops.handmocap.retarget_map_load(filepath=path) == {"FINISHED"}
        assert settings.bone_map().bones == detect_bone_map(target).bones
        bpy.context.view_layer.objects.active = source
        settings.include_wrist = False
        assert bpy.ops.handmocap.retarget() == {"FINISHED"}
        action = target.animation_data.action
        assert action.name == "grab_Hips_rig" and len(keys_of(action)) == 15 * 4
        settings.pairs[0].source = "pointer.01.R"
        with pytest.raises(RuntimeError, match=r"unknown source bones 'pointer.01.R'"):
            bpy.ops.handmocap.retarget()
    finally:
        retarget_ui.unregister()


@pytest.fixture
def generated_rigify_rig(monkeypatch: pytest.MonkeyPatch) -> Iterator[bpy.types.Object]:
    """The rig Rigify generates from its human metarig (``hand_fk.R``/``hand_ik.R``, no ``hand.R``), turned and
    scaled; the metarig is removed. The rig's UI script registers operator and panel classes, unregistered again
    afterwards (bpy 4.5 hangs at exit while a Python operator class is registered)."""
    metarig = rigify_metarig()
    registered = []
    register_class = bpy.utils.register_class

    def register_and_record(cls: type) -> None:
        register_class(cls)
        registered.append(cls)

    with monkeypatch.context() as patch:
        patch.setattr(bpy.utils, "register_class", register_and_record)
        bpy.ops.pose.rigify_generate()
    rig = bpy.data.objects["rig"]
    bpy.data.objects.remove(metarig)
    rig.location, rig.rotation_euler, rig.scale = (0.2, -0.5, 0.1), (0.0, 0.3, -0.6), (0.8, 0.8, 0.8)
    yield rig
    for cls in reversed(registered):
        bpy.utils.unregister_class(cls)


def layer(pairs: dict[str, str], prefix: str) -> dict[str, str]:
    """``pairs`` onto a generated Rigify rig's controls moved to its ``ORG-`` or ``DEF-`` bones."""
    return {ours: prefix + theirs.replace("hand_fk", "hand") for ours, theirs in pairs.items()}


def test_a_generated_rigify_rig_is_keyed_on_its_fk_controls_and_its_deform_bones_follow(generated_rigify_rig):
    target = generated_rigify_rig
    assert "hand.R" not in target.data.bones and "hand_fk.R" in target.data.bones
    source = captured_rig("right")
    bone_map = detect_bone_map(target, "right")
    assert bone_map.name == "rigify"
    pairs = bone_map.for_hand("right")
    assert pairs["hand.R"] == "hand_fk.R" and pairs["index.01.R"] == "f_index.01.R" and len(pairs) == 16

    # The arm in IK (as generated): the fingers follow the capture, the hand follows hand_ik.R.
    ik = retarget_capture(source, target, "rigify", action_name="ik")
    assert ik.name == "ik" and {path for path, _ in keys_of(ik)} == {
        f'pose.bones["{name}"].rotation_quaternion' for name in pairs.values()
    }
    fingers = {ours: theirs for ours, theirs in pairs.items() if ours != "hand.R"}
    for prefix in ("", "ORG-", "DEF-"):
        assert worst_angle(source, target, layer(fingers, prefix) if prefix else fingers) < 2.0

    # The arm in FK: hand_fk.R turns the hand, and the fingers, which hang below DEF-hand.R, still follow.
    target.pose.bones["upper_arm_parent.R"]["IK_FK"] = 1.0
    fk = retarget_capture(source, target, action_name="fk")
    assert target.animation_data.action == fk and len(keys_of(fk)) == 16 * 4
    for prefix in ("", "ORG-", "DEF-"):
        assert worst_angle(source, target, layer(pairs, prefix) if prefix else pairs) < 2.0


def nla_in_tweak_mode(target: bpy.types.Object) -> None:
    """The user editing an NLA strip: its action pushed down, the object in tweak mode."""
    action = key_user_action(target, ["mixamorig:Spine"])
    animation = target.animation_data
    animation.nla_tracks.new().strips.new("walk", 1, action)
    animation.action = None
    animation.use_tweak_mode = True


def test_a_target_in_nla_tweak_mode_is_refused_before_anything_is_created():
    from addon.ui import retarget_ui

    target = build_named_rig(MIXAMO, 5, 0.01, (np.pi / 2, 0.0, 0.0))
    source = captured_rig("right")
    nla_in_tweak_mode(target)
    actions = sorted(action.name for action in bpy.data.actions)
    with pytest.raises(RetargetError, match=r"^Hips_rig: its NLA is in tweak mode"):
        retarget_capture(source, target)
    assert sorted(action.name for action in bpy.data.actions) == actions
    retarget_ui.register()
    try:
        bpy.context.scene.handmocap_retarget.target_rig = target
        bpy.context.view_layer.objects.active = source
        with pytest.raises(RuntimeError, match=r"Hips_rig: its NLA is in tweak mode"):
            bpy.ops.handmocap.retarget()
    finally:
        retarget_ui.unregister()
    assert sorted(action.name for action in bpy.data.actions) == actions
    assert target.animation_data.use_tweak_mode


def test_a_failed_bake_removes_its_action_even_when_the_assignment_cannot_be_restored(monkeypatch):
    target = build_named_rig(MIXAMO, 6, 0.01, (np.pi / 2, 0.0, 0.0))
    source = captured_rig("right")
    user_action = key_user_action(target, ["mixamorig:Spine"])
    target.animation_data.nla_tracks.new().strips.new("walk", 1, user_action)
    modes = {bone.name: bone.rotation_mode for bone in target.pose.bones}

    def fail(*_args: object) -> None:
        target.animation_data.use_tweak_mode = True  # the action assignment is read-only from here on
        raise RuntimeError("out of memory")

    monkeypatch.setattr(retarget, "_write_rotations", fail)
    with pytest.raises(AttributeError) as error:
        retarget_capture(source, target, action_name="lost")
    assert "out of memory" in str(error.value.__context__)
    assert "lost" not in bpy.data.actions
    assert {bone.name: bone.rotation_mode for bone in target.pose.bones} == modes


def test_mixamo_bones_without_a_namespace_are_detected_and_keyed():
    target = build_named_rig(MIXAMO, 7, 0.01, (np.pi / 2, 0.0, 0.0))
    for bone in target.data.bones:
        bone.name = bone.name.removeprefix("mixamorig:")
    source = captured_rig("left")
    bone_map = detect_bone_map(target)
    assert bone_map.name == "mixamo" and bone_map.bones["index.01.L"] == "LeftHandIndex1"
    action = retarget_capture(source, target)
    assert len(keys_of(action)) == 16 * 4
    assert worst_angle(source, target, bone_map.for_hand("left")) < 2.0


def test_target_bone_names_with_quotes_and_backslashes_get_curves_that_resolve():
    target = build_named_rig(MIXAMO, 8, 0.01, (np.pi / 2, 0.0, 0.0))
    source = captured_rig("right")
    pairs = {}
    for ours, theirs in detect_bone_map(target, "right").for_hand("right").items():
        target.data.bones[theirs].name = pairs[ours] = theirs.replace("mixamorig:", 'Rig"A"\\')
    action = retarget_capture(source, target, BoneMap("quoted", "Quoted", pairs))
    fcurves = [fcurve for strip in action.layers[0].strips for bag in strip.channelbags for fcurve in bag.fcurves]
    assert len(fcurves) == 16 * 4
    bpy.context.scene.frame_set(3)
    for fcurve in fcurves:
        value = target.path_resolve(fcurve.data_path)[fcurve.array_index]
        assert value == pytest.approx(fcurve.evaluate(3), abs=1e-6)
    assert worst_angle(source, target, pairs) < 2.0


def test_a_source_rig_whose_action_has_no_slot_is_refused():
    source = captured_rig("right")
    other = build_hand_rig(bpy.context.scene.collection, default_hand_model(), BETA, "right")
    target = build_named_rig(MIXAMO, 9, 0.01, (np.pi / 2, 0.0, 0.0))
    other.animation_data_create().action = source.animation_data.action
    assert other.animation_data.action_slot is None  # the slot belongs to the rig the capture was made on
    actions = len(bpy.data.actions)
    with pytest.raises(RetargetError, match=r"its action grab has no slot assigned"):
        retarget_capture(other, target)
    other.animation_data.action_slot = source.animation_data.action.slots.new(id_type="OBJECT", name="spare")
    with pytest.raises(RetargetError, match=r"its action grab holds no keys for its slot spare"):
        retarget_capture(other, target)
    assert len(bpy.data.actions) == actions and target.animation_data is None
