"""A capture on one of our hand rigs, baked onto the user's own rig (Rigify, Mixamo, Unreal, VRM or a custom map).

``retarget_capture`` reads both armatures' rest frames, evaluates our rig's action from its F-curves at every
frame of its range (``core.hand_transfer.posed_rotations``, no ``frame_set``), solves the target's pose rotations
with ``core.hand_transfer.transfer_rotations`` and writes them as a **new** Action (one slot for the target object,
linear keys at every frame, written in bulk by ``keyframes.write_fcurve``). The rest poses are matched by full frames
(``hand_frames``): each finger bone takes the direction and flexion axis ours has in the palm frame, whatever the
target's rolls, rest pose or object transform. The wrist mode says what the hand bone does: nothing (``fingers``, the
default), the capture's turn since its first frame on top of the target's own pose (``relative``), or the capture's
camera-space orientation (``camera``). Only keyed bones get curves and have their rotation mode set to quaternions;
the target's existing actions, keys and other bones are never written. The new Action becomes the target's active
one (its previous one kept with a fake user), or goes into a new NLA track with the active action left as it was;
either way the FBX exporter bakes it like any other action.

Bones the bake does not key keep their own motion: those above the keyed ones (the arm, the hand in ``fingers``
mode) are evaluated per frame when the target has NLA tracks or drivers, or under the active action when it stays
active (``push_to_nla``); those below a keyed bone (Unreal's metacarpals) keep their pose rotation. Constraints on
keyed bones override the keys (a generated Rigify rig's ``ORG-``/``DEF-`` bones follow its controls, which the
``rigify`` preset maps). When constraints make the bones the fingers hang from follow the keys (a generated Rigify
rig's fingers hang below ``DEF-hand.R``, which follows the hand control), the solve is repeated with the keys in
place until those bones stop moving. On a Rigify arm the hand is keyed on the control its IK-FK switch shows
(``rigify_arm``: ``hand_ik.R`` in IK, as generated, ``hand_fk.R`` in FK), and the report says so.

Bone maps are saved as JSON in the extension's user folder (``bone_map_folder``) or at any given path.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path

import bpy
import numpy as np

from ..core import hand_transfer, palm, retarget, rotations
from ..core.hand_transfer import WRIST_MODES
from ..core.retarget import BoneMap, RetargetError
from ..core.skeleton import blender_bone_names
from ..inference.report import Report, log_report
from . import hand_frames, rigify_arm
from .keyframes import assign_action, rest_axes, rotation_path, set_keys, write_fcurve
from .writable import refuse_unwritable

log = logging.getLogger(__name__)

ADDON_PACKAGE = __package__.rpartition(".")[0]
BONE_MAP_FOLDER = "bone_maps"
MAX_SOLVES = 6
"""How many times the solve may run when constraints make the target's bones depend on the new keys."""
SETTLED = 1e-5
"""The largest change of an evaluated rotation-matrix entry between two solves that counts as none."""


def bone_map_folder() -> Path:
    """The extension's user folder for bone maps (created); only where the add-on runs as an extension."""
    if not ADDON_PACKAGE.startswith("bl_ext."):
        raise RetargetError("bone maps have no user folder outside the installed extension; give a file path")
    return Path(bpy.utils.extension_path_user(ADDON_PACKAGE, path=BONE_MAP_FOLDER, create=True))


def _map_path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    return path if path.suffix == ".json" or path.is_absolute() else bone_map_folder() / f"{path.name}.json"


def save_bone_map(bone_map: BoneMap, path: str | Path | None = None) -> Path:
    """Write ``bone_map`` as JSON at ``path``, or as ``<name>.json`` in ``bone_map_folder``; returns the file."""
    return retarget.write_bone_map(bone_map, _map_path(path or bone_map.name))


def load_bone_map(name_or_path: str | Path) -> BoneMap:
    """A preset by key (``"mixamo"``), a map saved in ``bone_map_folder`` by name, or a JSON file by path."""
    if str(name_or_path) in retarget.PRESETS:
        return retarget.PRESETS[str(name_or_path)]
    return retarget.read_bone_map(_map_path(name_or_path))


def source_hand(rig: bpy.types.Object) -> str:
    """``"right"`` or ``"left"``: the side whose 16 bones ``rig`` has (one of our hand rigs)."""
    if rig is None or rig.type != "ARMATURE":
        raise RetargetError(f"{getattr(rig, 'name', 'nothing')} is not an armature")
    for hand in retarget.SIDES:
        if all(name in rig.data.bones for name in blender_bone_names(hand)):
            return hand
    raise RetargetError(f"{rig.name} is not a handmocap hand rig (it lacks hand.R, index.01.R … or their .L twins)")


def detect_bone_map(target: bpy.types.Object, hand: str | None = None) -> BoneMap:
    """The preset that fits ``target``'s bone names (``core.retarget.detect_bone_map``)."""
    if target is None or target.type != "ARMATURE":
        raise RetargetError(f"{getattr(target, 'name', 'nothing')} is not an armature")
    return retarget.detect_bone_map([bone.name for bone in target.data.bones], target.name, hand)


def retarget_capture(
    source_rig: bpy.types.Object,
    target_rig: bpy.types.Object,
    bone_map: BoneMap | str | None = None,
    wrist: str = "fingers",
    limits: Mapping[str, float] | None = None,
    action_name: str | None = None,
    *,
    frame_range: tuple[int, int] | None = None,
    push_to_nla: bool = False,
    report: Report = log_report,
) -> bpy.types.Action:
    """Bake the active action of our hand rig ``source_rig`` onto ``target_rig`` as a new Action (module docstring).

    Args:
        source_rig: one of our hand rigs (``rig.build_hand_rig``'s) with a capture as its active action and the
            action's slot for it assigned.
        target_rig: the user's armature.
        bone_map: a ``BoneMap``, a preset key or saved map name (``load_bone_map``), or ``None`` to detect one.
        wrist: ``"fingers"`` (the target's hand bone untouched), ``"relative"`` (the capture's hand turn since the
            first frame, on the target's hand from where its arm holds it) or ``"camera"`` (the capture's hand
            orientation copied in world space); ``core.hand_transfer.WRIST_MODES``.
        limits: ``{our bone name: largest angle of the target bone's pose rotation, radians}``.
        action_name: the new Action's name (default ``<source action>_<target>``).
        frame_range: first and last frame (default: the source action's range); a key on every frame.
        push_to_nla: put the Action in a new NLA track named after it instead of making it the active action.
        report: ``report(level, message)``: which bones get keys, and warnings (a Rigify switch hiding them).

    Returns:
        The new Action. On failure it is removed (even when putting the rest back fails) and the target's animation
        assignment and rotation modes are as before.

    Raises:
        RetargetError: before anything is created, when the source is not one of our rigs, its action or slot is
        missing, the target's NLA is in tweak mode, the wrist mode is unknown, or the map does not fit the target
        (a missing bone, fewer than two knuckles, no hand bone for a wrist mode that keys it).
    """
    hand = source_hand(source_rig)
    if target_rig is None or target_rig.type != "ARMATURE" or target_rig == source_rig:
        raise RetargetError(
            f"{getattr(target_rig, 'name', 'nothing')} cannot take the capture: choose another armature"
        )
    refuse_unwritable(target_rig, RetargetError)
    if wrist not in WRIST_MODES:
        raise RetargetError(f"wrist mode {wrist!r}: expected one of {', '.join(WRIST_MODES)}")
    if bone_map is None:
        bone_map = detect_bone_map(target_rig, hand)
    elif isinstance(bone_map, str):
        bone_map = load_bone_map(bone_map)
    keys_hand = wrist != "fingers"
    our_hand = blender_bone_names(hand)[0]
    pairs = rigify_arm.hand_control(target_rig, _checked_pairs(target_rig, bone_map, hand), hand, keys_hand, report)
    if keys_hand and our_hand not in pairs:
        raise RetargetError(f"bone map {bone_map.name} maps no hand bone ({our_hand}); wrist mode {wrist!r} keys it")
    layout = hand_frames.hand_layout(pairs, hand, target_rig.name)
    keyed = [our_hand] * keys_hand + list(layout.fingers)
    source_action = source_rig.animation_data.action if source_rig.animation_data else None
    if source_action is None:
        raise RetargetError(f"{source_rig.name} has no active action to retarget")
    if source_rig.animation_data.action_slot is None:
        raise RetargetError(
            f"{source_rig.name}: its action {source_action.name} has no slot assigned; pick one in the Action editor"
        )
    start, end = frame_range or (round(source_action.frame_range[0]), round(source_action.frame_range[1]))
    frames = np.arange(int(start), int(end) + 1, dtype=np.float64)
    if len(frames) == 0:
        raise RetargetError(f"frame range {start}–{end} is empty")
    angle_limits = _limit_array(limits, pairs, keyed)
    source_palm, source_fingers = _source_frames(source_rig, hand, layout, frames)
    source_world = hand_frames.world_rotation(source_rig)

    target_names = [bone.name for bone in sorted(target_rig.data.bones, key=lambda bone: len(bone.parent_recursive))]
    target = hand_frames.target_hand(target_rig, target_names, pairs, layout, hand)
    keyed_bones = [pairs[ours] for ours in keyed]
    read = sorted({target_names.index(name) for name in keyed_bones} | {target.palm_bone})

    animation = target_rig.animation_data
    previous = None if animation is None else (animation.action, animation.action_slot)
    fake_user = None if previous is None or previous[0] is None else previous[0].use_fake_user
    modes = {name: target_rig.pose.bones[name].rotation_mode for name in keyed_bones}
    action = bpy.data.actions.new(action_name or f"{source_action.name}_{target_rig.name}")
    track = None
    try:
        slot = action.slots.new(id_type="OBJECT", name=target_rig.name)
        channelbag = action.layers.new("Layer").strips.new(type="KEYFRAME").channelbag(slot, ensure=True)
        if not push_to_nla:
            assign_action(target_rig, action, slot)  # before evaluating: the user's action stops driving the arm
        target_posed, target_basis = _target_pose(target_rig, target_names, read, frames, action)
        hand_basis = target_basis[:, target.hand] if keys_hand else None  # the hand's own pose, before the keys

        def solve(posed: np.ndarray, basis: np.ndarray) -> np.ndarray:
            """``(T, K, 4)`` the keyed bones' pose rotations, given ``_target_pose``'s evaluation."""
            if hand_basis is not None:
                basis = basis.copy()
                basis[:, target.hand] = hand_basis
            return hand_transfer.transfer_rotations(
                source_palm, source_fingers, source_world, target, wrist, posed, basis, angle_limits
            )

        fcurves = _write_rotations(channelbag, keyed_bones, frames, solve(target_posed, target_basis))
        for name in keyed_bones:
            target_rig.pose.bones[name].rotation_mode = "QUATERNION"
        if push_to_nla:
            track = (target_rig.animation_data or target_rig.animation_data_create()).nla_tracks.new()
            track.name = action.name
            track.strips.new(action.name, int(frames[0]), action).action_slot = slot
        if _has_constraints(target_rig):
            for solves in range(2, MAX_SOLVES + 2):  # the number the next solve would be; the first is done
                posed, basis = _target_pose(target_rig, target_names, read, frames, action, every_frame=True)
                if _settled(posed, target_posed) and _settled(basis, target_basis):
                    break
                if solves > MAX_SOLVES:
                    log.warning(
                        "%s: the bones above the mapped ones still move after %d solves", target_rig.name, MAX_SOLVES
                    )
                    break
                target_posed, target_basis = posed, basis
                _overwrite_rotations(fcurves, frames, solve(posed, basis))
    except BaseException:
        try:
            _undo(target_rig, previous, fake_user, track, modes)
        finally:
            bpy.data.actions.remove(action)
        raise
    hand_note = f"the hand on {pairs[our_hand]} ({wrist})" if keys_hand else "the hand untouched"
    report(
        "INFO",
        f"{target_rig.name}: {len(layout.fingers)} finger bones keyed ({pairs[layout.fingers[0]]} …), {hand_note}, "
        f"frames {start}–{end}, bone map {bone_map.name}",
    )
    return action


def _source_frames(
    rig: bpy.types.Object, hand: str, layout: hand_frames.HandLayout, frames: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Our posed palm frame ``(T, 3, 3)`` and the posed anatomical frames of ``layout.fingers`` ``(T, N, 3, 3)``,
    our armature space, at ``frames``."""
    names = blender_bone_names(hand)
    posed = _source_posed(rig, hand, frames)
    rest = rest_axes(rig, names)
    palm_rest = hand_frames.rest_palm(rig, names[0], layout.knuckles, hand)
    columns = [names.index(name) for name in layout.fingers]
    finger_rest = hand_frames.rest_finger_frames(rig, list(layout.fingers), layout.fingers, palm_rest, hand)
    return palm.carried(posed[:, 0], rest[0], palm_rest), palm.carried(posed[:, columns], rest[columns], finger_rest)


def _checked_pairs(target: bpy.types.Object, bone_map: BoneMap, hand: str) -> dict[str, str]:
    """``{our bone: target bone}`` of ``hand``'s side, each target bone present."""
    pairs = bone_map.for_hand(hand)
    if not pairs:
        raise RetargetError(f"bone map {bone_map.name} maps no {hand}-hand bones")
    missing = [theirs for theirs in pairs.values() if theirs not in target.data.bones]
    if missing:
        raise RetargetError(f"{target.name} lacks the bones {', '.join(missing)} that bone map {bone_map.name} names")
    return pairs


def _limit_array(limits: Mapping[str, float] | None, pairs: dict[str, str], keyed: list[str]) -> np.ndarray:
    """``(K,)`` the angle limit of each keyed bone (``keyed``, our names), ``inf`` where none is given."""
    limits = dict(limits or {})
    unknown = [name for name in limits if name not in pairs]
    if unknown:
        raise RetargetError(f"limits name bones the map does not carry: {', '.join(unknown)}")
    return np.array([limits.get(ours, np.inf) for ours in keyed], dtype=np.float64)


def _channelbag(action: bpy.types.Action, slot: bpy.types.ActionSlot) -> bpy.types.ActionChannelbag | None:
    for layer in action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(slot)
            if bag is not None:
                return bag
    return None


def _source_posed(rig: bpy.types.Object, hand: str, frames: np.ndarray) -> np.ndarray:
    """``(T, 16, 3, 3)`` our bones' posed frames (armature space) from the F-curves of the active action's assigned
    slot at ``frames``; a channel without a curve keeps the bone's current value."""
    names = blender_bone_names(hand)
    animation = rig.animation_data
    bag = _channelbag(animation.action, animation.action_slot)
    if bag is None:
        raise RetargetError(
            f"{rig.name}: its action {animation.action.name} holds no keys for its slot "
            f"{animation.action_slot.name_display}"
        )
    local = np.empty((len(frames), len(names), 4))
    for column, name in enumerate(names):
        pose_bone = rig.pose.bones[name]
        if pose_bone.rotation_mode != "QUATERNION":
            raise RetargetError(f"{rig.name}: bone {name} rotates in {pose_bone.rotation_mode}, not quaternions")
        for component in range(4):
            fcurve = bag.fcurves.find(rotation_path(name), index=component)
            if fcurve is None:
                local[:, column, component] = pose_bone.rotation_quaternion[component]
            else:
                local[:, column, component] = [fcurve.evaluate(frame) for frame in frames]
    rest = rest_axes(rig, names)
    parents = [names.index(rig.data.bones[name].parent.name) if rig.data.bones[name].parent else -1 for name in names]
    return hand_transfer.posed_rotations(rest, parents, rotations.normalize(local))


def _write_rotations(
    channelbag: bpy.types.ActionChannelbag, bones: list[str], frames: np.ndarray, quats: np.ndarray
) -> list[bpy.types.FCurve]:
    """Four ``rotation_quaternion`` F-curves (w, x, y, z) per bone, grouped by bone, in ``bones`` order.

    Args:
        bones: ``(K,)`` target bone names.
        frames: ``(T,)`` Blender frames.
        quats: ``(T, K, 4)`` pose rotations (w, x, y, z).
    """
    fcurves = []
    for column, bone in enumerate(bones):
        group = channelbag.groups.new(bone)
        for component in range(4):
            fcurve = write_fcurve(channelbag, rotation_path(bone), component, frames, quats[:, column, component])
            fcurve.group = group
            fcurves.append(fcurve)
    return fcurves


def _overwrite_rotations(fcurves: list[bpy.types.FCurve], frames: np.ndarray, quats: np.ndarray) -> None:
    """New values for ``_write_rotations``' curves: ``quats`` ``(T, K, 4)`` in the same bone order."""
    for position, fcurve in enumerate(fcurves):
        set_keys(fcurve, frames, quats[:, position // 4, position % 4])


def _has_constraints(target: bpy.types.Object) -> bool:
    """Whether any pose bone has a constraint: then unmapped bones above mapped ones may follow the new keys."""
    return any(len(pose_bone.constraints) for pose_bone in target.pose.bones)


def _settled(now: np.ndarray, before: np.ndarray) -> bool:
    """Whether two evaluations (``(T, M, …)`` and ``(T or 1, M, …)``) agree within ``SETTLED``."""
    return bool(np.max(np.abs(now - before), initial=0.0) <= SETTLED)


def _target_pose(
    target: bpy.types.Object,
    names: list[str],
    read: list[int],
    frames: np.ndarray,
    action: bpy.types.Action,
    every_frame: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """The target's evaluated posed frames ``(T or 1, M, 3, 3)`` and pose rotations ``(T or 1, M, 4)``, read for the
    bones ``read`` (indices into ``names``: the keyed bones and the fingers' palm bone) and their ancestors: per frame
    when ``every_frame`` or when its animation (NLA tracks, drivers, an active action other than the new ``action``)
    can move them, once otherwise; the other rows hold identities."""
    bones = target.data.bones
    needed = {names[position] for position in read}
    needed |= {ancestor.name for name in list(needed) for ancestor in bones[name].parent_recursive}
    animation = target.animation_data
    moving = every_frame or (
        animation is not None
        and (len(animation.nla_tracks) > 0 or len(animation.drivers) > 0 or animation.action not in (None, action))
    )
    scene = bpy.context.scene
    current = (scene.frame_current, scene.frame_subframe)
    steps = frames if moving else frames[:1]
    if not moving:
        bpy.context.view_layer.update()  # pose matrices as the present channels give them (a script may have set some)
    posed = np.tile(np.eye(3), (len(steps), len(names), 1, 1))
    basis = np.tile(rotations.identity_quat(), (len(steps), len(names), 1))
    rows = [(names.index(name), target.pose.bones[name]) for name in needed]
    try:
        for step, frame in enumerate(steps):
            if moving:
                scene.frame_set(int(frame))
            for row, pose_bone in rows:
                posed[step, row] = np.array(pose_bone.matrix.to_quaternion().to_matrix())
                basis[step, row] = pose_bone.matrix_basis.to_quaternion()
    finally:
        if moving:
            scene.frame_set(current[0], subframe=current[1])
    return posed, basis


def _undo(
    target: bpy.types.Object,
    previous: tuple[bpy.types.Action | None, bpy.types.ActionSlot | None] | None,
    fake_user: bool | None,
    track: bpy.types.NlaTrack | None,
    modes: dict[str, str],
) -> None:
    """Put back the target's rotation modes (``{bone: mode}``), NLA tracks and action assignment, in that order (the
    later steps touch the animation data, which is what can refuse)."""
    for name, mode in modes.items():
        target.pose.bones[name].rotation_mode = mode
    if track is not None:
        target.animation_data.nla_tracks.remove(track)
    if previous is None:
        target.animation_data_clear()
    else:
        target.animation_data.action = previous[0]
        if previous[0] is not None:
            target.animation_data.action_slot = previous[1]
            previous[0].use_fake_user = fake_user
