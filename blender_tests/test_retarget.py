"""Retargeting in real Blender, its bookkeeping: a capture on our rig baked onto a Rigify human metarig, a generated
Rigify rig, Mixamo- and Unreal-named rigs (``hand_rigs``, shaped unlike ours): each finger bone points in the palm
frame where ours does, the user's actions and other bones are untouched, the finger keys are the same in every wrist
mode, detection finds each rig's preset, a Rigify switch that would hide the keys is reported, and the rigs, maps and
states that cannot take a capture are refused before anything is created. The sample on many rig shapes in every
wrist mode: ``test_retarget_rigs``."""

from __future__ import annotations

import types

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
from addon.core.hand_transfer import WRIST_MODES
from addon.core.retarget import BoneMap, RetargetError
from addon.core.skeleton import PALM_BONES, blender_bone_names
from addon.ui import retarget_ui
from blender_tests.hand_rigs import MIXAMO, UNREAL, build_character, finger_error

BETA = np.array([0.5, -0.4, 0.3, -0.2, 0.4, -0.1, 0.2, 0.1, -0.3, 0.2])
FRAMES = 8
FRAME_RANGE = range(1, FRAMES + 1)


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


CASES = {
    "rigify_metarig": (rigify_metarig, "left", ["spine", "upper_arm.L", "palm.01.L"], False),
    "mixamo": (lambda: build_character(MIXAMO, 1, rotation=(np.pi / 2, 0.0, 0.0), scale=0.01), "right",
               ["mixamorig:Spine", "mixamorig:RightArm"], True),
    "unreal": (lambda: build_character(UNREAL, 2, rotation=(0.0, 0.0, np.pi / 2)), "left",
               ["spine_01", "index_metacarpal_l", "index_01_l"], False),
}  # fmt: skip


def curves_on(names) -> set[str]:
    return {f'pose.bones["{name}"].rotation_quaternion' for name in names}


@pytest.mark.parametrize("preset", list(CASES))
def test_target_fingers_follow_the_capture_in_the_palm_and_the_users_work_is_untouched(preset):
    build_target, hand, user_bones, push_to_nla = CASES[preset]
    target = build_target()
    user_action = key_user_action(target, user_bones)
    before = keys_of(user_action)
    source = captured_rig(hand)
    bone_map = detect_bone_map(target)
    assert bone_map.name == preset
    pairs = bone_map.for_hand(hand)
    assert len(pairs) == 16
    hand_bone = pairs[blender_bone_names(hand)[0]]
    fingers = [theirs for theirs in pairs.values() if theirs != hand_bone]
    others = {bone.name: bone.rotation_mode for bone in target.pose.bones if bone.name not in fingers}
    channels = {name: tuple(target.pose.bones[name].matrix_basis.col[0]) for name in others}

    action = retarget_capture(source, target, push_to_nla=push_to_nla)

    assert {path for path, _ in keys_of(action)} == curves_on(fingers)  # fingers only: the hand is not keyed
    assert finger_error(source, target, pairs, hand, FRAME_RANGE) < 2.0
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


def test_the_finger_keys_are_the_same_in_every_wrist_mode_and_only_the_wrist_modes_key_the_hand():
    target = rigify_metarig()
    source = captured_rig("right")
    keys = {wrist: keys_of(retarget_capture(source, target, wrist=wrist, action_name=wrist)) for wrist in WRIST_MODES}
    hand_curves = {
        (path, index) for path, index in keys["camera"] if path == 'pose.bones["hand.R"].rotation_quaternion'
    }
    assert len(hand_curves) == 4 and len(keys["fingers"]) == 15 * 4
    assert keys["relative"].keys() == keys["camera"].keys() == keys["fingers"].keys() | hand_curves
    for wrist in ("relative", "camera"):
        assert all(np.max(np.abs(keys[wrist][curve] - co)) < 1e-5 for curve, co in keys["fingers"].items())
    assert np.max(np.abs(keys["relative"][hand_curves.pop()] - keys["camera"][hand_curves.pop()])) > 0.01


def test_custom_maps_round_trip_and_unmapped_rigs_get_a_clear_message(tmp_path):
    target = build_character(UNREAL, 3)
    for bone in target.data.bones:
        bone.name = "Robot_" + bone.name
    source = captured_rig("left")
    with pytest.raises(RetargetError, match=r"^pelvis_rig: no bone map fits its \d+ bones .*J_Bip_L_Index1"):
        retarget_capture(source, target)
    bones = {"hand.L": "Robot_hand_l"}
    for finger, theirs in (("index", "index"), ("little", "pinky")):
        bones |= {f"{finger}.0{k}.L": f"Robot_{theirs}_0{k}_l" for k in (1, 2, 3)}
    custom = BoneMap("robot", "Robot", bones)
    path = save_bone_map(custom, tmp_path / "robot.json")
    assert load_bone_map(path) == custom and load_bone_map("unreal").name == "unreal"
    action = retarget_capture(source, target, bone_map=load_bone_map(path))
    assert {path for path, _ in keys_of(action)} == curves_on(set(bones.values()) - {"Robot_hand_l"})
    assert finger_error(source, target, bones, "left", FRAME_RANGE) < 2.0
    with pytest.raises(RetargetError, match=r"lacks the bones hand_l, thumb_01_l, thumb_02_l"):
        retarget_capture(source, target, bone_map="unreal")
    one_finger = BoneMap("claw", "Claw", {name: theirs for name, theirs in bones.items() if "little" not in name})
    one_knuckle = r"^pelvis_rig: the bone map holds 1 of the knuckle bones index.01.L, .*; the palm needs two of them$"
    with pytest.raises(RetargetError, match=one_knuckle):
        retarget_capture(source, target, bone_map=one_finger)
    handless = BoneMap("handless", "Handless", {name: theirs for name, theirs in bones.items() if name != "hand.L"})
    assert len(keys_of(retarget_capture(source, target, bone_map=handless))) == 6 * 4  # the palm from their parent
    with pytest.raises(RetargetError, match=r"^bone map handless maps no hand bone \(hand.L\); wrist mode 'camera'"):
        retarget_capture(source, target, bone_map=handless, wrist="camera")
    with pytest.raises(RetargetError, match=r"^wrist mode 'world': expected one of fingers, relative, camera$"):
        retarget_capture(source, target, bone_map=custom, wrist="world")


def test_operators_detect_save_load_and_retarget(tmp_path):
    from addon.ui import retarget_ui

    retarget_ui.register()
    try:
        target = build_character(MIXAMO, 4, rotation=(np.pi / 2, 0.0, 0.0), scale=0.01)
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
        assert settings.wrist == "FINGERS"
        assert bpy.ops.handmocap.retarget() == {"FINISHED"}
        action = target.animation_data.action
        assert action.name == "grab_Hips_rig" and len(keys_of(action)) == 15 * 4
        settings.wrist = "RELATIVE"
        assert bpy.ops.handmocap.retarget() == {"FINISHED"}
        assert len(keys_of(target.animation_data.action)) == 16 * 4
        settings.pairs[0].source = "pointer.01.R"
        with pytest.raises(RuntimeError, match=r"unknown source bones 'pointer.01.R'"):
            bpy.ops.handmocap.retarget()
    finally:
        retarget_ui.unregister()


def test_a_generated_rigify_rig_keeps_its_preset_and_a_switch_that_would_hide_the_keys_is_warned_about(
    generated_rigify_rig,
):
    target = generated_rigify_rig
    source = captured_rig("right")
    bone_map = detect_bone_map(target, "right")
    assert bone_map.name == "rigify"
    pairs = bone_map.for_hand("right")
    assert pairs["hand.R"] == "hand_fk.R" and pairs["index.01.R"] == "f_index.01.R" and len(pairs) == 16
    messages = []
    switch = target.pose.bones["upper_arm_parent.R"]
    switch["IK_FK"] = 0.3
    action = retarget_capture(source, target, wrist="relative", report=lambda *message: messages.append(message))
    assert 'pose.bones["hand_ik.R"].rotation_quaternion' in {path for path, _ in keys_of(action)}
    assert messages[:2] == [
        ("INFO", "rig: the right arm is in IK (upper_arm_parent.R IK_FK = 0.3): the hand is keyed on hand_ik.R, "
                 "the fingers on their controls"),
        ("WARNING", "rig: upper_arm_parent.R IK_FK is 0.3, between IK and FK: the keys on hand_ik.R show only 70%"),
    ]  # fmt: skip
    messages.clear()
    switch["IK_FK"] = 1.0
    switch.keyframe_insert('["IK_FK"]', frame=1)
    retarget_capture(source, target, wrist="camera", push_to_nla=True, report=lambda *message: messages.append(message))
    assert ("WARNING", "rig: upper_arm_parent.R IK_FK is animated: the keys on hand_fk.R are hidden wherever it moves "
                       "to IK") in messages  # fmt: skip
    messages.clear()
    retarget_capture(source, target, report=lambda *message: messages.append(message))
    assert [level for level, _ in messages] == ["INFO", "INFO"]  # fingers only: the switch hides nothing


def nla_in_tweak_mode(target: bpy.types.Object) -> None:
    """The user editing an NLA strip: its action pushed down, the object in tweak mode."""
    action = key_user_action(target, ["mixamorig:Spine"])
    animation = target.animation_data
    animation.nla_tracks.new().strips.new("walk", 1, action)
    animation.action = None
    animation.use_tweak_mode = True


def test_a_target_in_nla_tweak_mode_is_refused_before_anything_is_created():
    from addon.ui import retarget_ui

    target = build_character(MIXAMO, 5, rotation=(np.pi / 2, 0.0, 0.0), scale=0.01)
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
    target = build_character(MIXAMO, 6, rotation=(np.pi / 2, 0.0, 0.0), scale=0.01)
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


def test_mixamo_bones_without_a_namespace_are_detected_and_keyed_hand_and_fingers():
    target = build_character(MIXAMO, 7, rotation=(np.pi / 2, 0.0, 0.0), scale=0.01)
    for bone in target.data.bones:
        bone.name = bone.name.removeprefix("mixamorig:")
    source = captured_rig("left")
    bone_map = detect_bone_map(target)
    assert bone_map.name == "mixamo" and bone_map.bones["index.01.L"] == "LeftHandIndex1"
    action = retarget_capture(source, target, wrist="relative")
    assert len(keys_of(action)) == 16 * 4
    assert finger_error(source, target, bone_map.for_hand("left"), "left", FRAME_RANGE) < 2.0


def test_target_bone_names_with_quotes_and_backslashes_get_curves_that_resolve():
    target = build_character(MIXAMO, 8, rotation=(np.pi / 2, 0.0, 0.0), scale=0.01)
    source = captured_rig("right")
    pairs = {}
    for ours, theirs in detect_bone_map(target, "right").for_hand("right").items():
        target.data.bones[theirs].name = pairs[ours] = theirs.replace("mixamorig:", 'Rig"A"\\')
    action = retarget_capture(source, target, BoneMap("quoted", "Quoted", pairs), wrist="camera")
    fcurves = [fcurve for strip in action.layers[0].strips for bag in strip.channelbags for fcurve in bag.fcurves]
    assert len(fcurves) == 16 * 4
    bpy.context.scene.frame_set(3)
    for fcurve in fcurves:
        value = target.path_resolve(fcurve.data_path)[fcurve.array_index]
        assert value == pytest.approx(fcurve.evaluate(3), abs=1e-6)
    assert finger_error(source, target, pairs, "right", FRAME_RANGE) < 2.0


def test_a_source_rig_whose_action_has_no_slot_is_refused():
    source = captured_rig("right")
    other = build_hand_rig(bpy.context.scene.collection, default_hand_model(), BETA, "right")
    target = build_character(MIXAMO, 9, rotation=(np.pi / 2, 0.0, 0.0), scale=0.01)
    other.animation_data_create().action = source.animation_data.action
    assert other.animation_data.action_slot is None  # the slot belongs to the rig the capture was made on
    actions = len(bpy.data.actions)
    with pytest.raises(RetargetError, match=r"its action grab has no slot assigned"):
        retarget_capture(other, target)
    other.animation_data.action_slot = source.animation_data.action.slots.new(id_type="OBJECT", name="spare")
    with pytest.raises(RetargetError, match=r"its action grab holds no keys for its slot spare"):
        retarget_capture(other, target)
    assert len(bpy.data.actions) == actions and target.animation_data is None


def reparent(rig: bpy.types.Object, bone: str, parent: str | None) -> None:
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    edit = rig.data.edit_bones[bone]
    edit.use_connect = False
    edit.parent = rig.data.edit_bones[parent] if parent else None
    bpy.ops.object.mode_set(mode="OBJECT")


def test_fingers_that_hang_from_no_hand_or_from_another_finger_are_refused_before_anything_is_created():
    source = captured_rig("left")
    target = build_character(UNREAL, 10)
    actions = len(bpy.data.actions)
    reparent(target, "pinky_01_l", "index_03_l")
    with pytest.raises(RetargetError, match=r"^pelvis_rig: finger bone pinky_01_l hangs from index_03_l, another"):
        retarget_capture(source, target)
    reparent(target, "pinky_01_l", None)
    with pytest.raises(RetargetError, match=r"^pelvis_rig: finger bone pinky_01_l has no parent, so no hand to hang"):
        retarget_capture(source, target)
    assert len(bpy.data.actions) == actions and target.animation_data is None


def test_detect_bone_map_speaks_of_the_captures_hand(registered):
    source = captured_rig("right")
    settings = bpy.context.scene.handmocap_retarget
    settings.target_rig = build_character(MIXAMO, 1)
    bpy.context.view_layer.objects.active = source  # the capture, as the Retarget section asks
    operator = types.SimpleNamespace(reports=[])
    operator.report = lambda level, message: operator.reports.append((*level, message))
    assert retarget_ui.HANDMOCAP_OT_retarget_detect.execute(operator, bpy.context) == {"FINISHED"}
    assert operator.reports == [("INFO", "Mixamo: 16 of 16 right-hand bones mapped")]
    assert sorted(pair.source for pair in settings.pairs) == sorted(blender_bone_names("right"))
    # A rig no preset fits: the bones looked for are the right hand's.
    settings.target_rig = build_character(UNREAL, 3)
    for bone in settings.target_rig.data.bones:
        bone.name = "Robot_" + bone.name
    bpy.context.view_layer.objects.active = source
    operator.reports.clear()
    assert retarget_ui.HANDMOCAP_OT_retarget_detect.execute(operator, bpy.context) == {"CANCELLED"}
    (level, message), *_ = [report for report in operator.reports]
    assert level == "ERROR" and "looked for right-hand bones: " in message and "RightHandIndex1" in message
    assert ".L " not in message and "Left" not in message
