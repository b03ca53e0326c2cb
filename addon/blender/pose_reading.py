"""Our hand rig's pose and the target's, as the retargeting solve reads them (``retarget``).

Our rig is read from its action's F-curves (evaluated at any frame, no ``frame_set``); the target is evaluated by
Blender, per frame only where its own animation can move the bones read.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core import hand_transfer, rotations
from ..core.retarget import RetargetError
from ..core.skeleton import blender_bone_names
from .keyframes import rest_axes, rotation_path


def channelbag_of(action: bpy.types.Action, slot: bpy.types.ActionSlot) -> bpy.types.ActionChannelbag | None:
    """The channels ``action`` holds for ``slot`` (its first keyframe strip's), ``None`` where it holds none."""
    for layer in action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(slot)
            if bag is not None:
                return bag
    return None


def source_posed(rig: bpy.types.Object, hand: str, frames: np.ndarray) -> np.ndarray:
    """``(T, 16, 3, 3)`` our bones' posed frames (armature space) from the F-curves of the active action's assigned
    slot at ``frames``; a channel without a curve keeps the bone's current value."""
    names = blender_bone_names(hand)
    animation = rig.animation_data
    bag = channelbag_of(animation.action, animation.action_slot)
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


def target_pose(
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
