"""Several hand rigs as one armature, for a format that carries one skeleton (``.bvh``).

``joined_rig`` builds a new armature holding every bone of the given rigs (their names differ: ``hand.R`` …,
``hand.L`` …; each hand's bones keep their heads, tails, rolls and parents, so each hand bone is a root) with the
rigs' shared transform, and a new Action holding every F-curve of the rigs' active actions, keys copied in bulk
(frames, values, interpolation, handles). Posed, it is the rigs posed: the same bones with the same channels.
Blender's BVH exporter writes an armature with several roots under a still root of its own (``__0``), each hand
root with position channels.
"""

from __future__ import annotations

import logging

import bpy
import numpy as np

from ..core.errors import HandMocapError
from .keyframes import assign_action
from .pose_reading import channelbag_of
from .rig import edit_mode

log = logging.getLogger(__name__)

KEY_VECTORS: tuple[str, ...] = ("co", "handle_left", "handle_right")
"""A keyframe's 2D members (frame, value), copied as ``[x0, y0, x1, y1, …]``."""
KEY_ENUMS: tuple[str, ...] = ("interpolation", "handle_left_type", "handle_right_type")
"""A keyframe's enum members, copied as the integers ``foreach_get`` gives."""


class JoinError(HandMocapError, ValueError):
    """Rigs cannot be joined: bones of the same name in two of them, different transforms, or no action."""


def joined_rig(rigs: list[bpy.types.Object], name: str = "HandRigs") -> bpy.types.Object:
    """A new armature object, linked beside the first rig, with every bone and animation channel of ``rigs``.

    Args:
        rigs: armatures with the same object transform, no bone name twice among them, each with an active action
            and its slot.
        name: the new object's (and armature's and Action's) name.

    Returns:
        The new armature object, its new Action assigned.

    Raises:
        JoinError: before anything is created, for a bone name in two rigs, rigs that stand differently, or a rig
            without an action.
    """
    seen: dict[str, str] = {}
    for rig in rigs:
        for bone in rig.data.bones:
            if bone.name in seen:
                raise JoinError(f"{rig.name} and {seen[bone.name]} both have a bone {bone.name}; cannot join them")
            seen[bone.name] = rig.name
        if not np.allclose(np.array(rig.matrix_world), np.array(rigs[0].matrix_world), atol=1e-6):
            raise JoinError(f"{rig.name} stands elsewhere than {rigs[0].name}; their bones cannot share one object")
        if rig.animation_data is None or rig.animation_data.action is None or rig.animation_data.action_slot is None:
            raise JoinError(f"{rig.name} has no action (with its slot) to join")
    joined = bpy.data.objects.new(name, bpy.data.armatures.new(name))
    for collection in rigs[0].users_collection:
        collection.objects.link(joined)
    joined.matrix_world = rigs[0].matrix_world.copy()
    with edit_mode(joined) as edit_bones:
        for rig in rigs:
            made = {}
            for bone in rig.data.bones:
                edit_bone = edit_bones.new(bone.name)
                edit_bone.head, edit_bone.tail = bone.head_local, bone.tail_local
                edit_bone.matrix = bone.matrix_local  # the roll, with the head and tail it already has
                made[bone.name] = edit_bone
            for bone in rig.data.bones:
                if bone.parent is not None:
                    made[bone.name].parent = made[bone.parent.name]
                    made[bone.name].use_connect = bone.use_connect
    for rig in rigs:
        for pose_bone in rig.pose.bones:
            joined.pose.bones[pose_bone.name].rotation_mode = pose_bone.rotation_mode
    action = bpy.data.actions.new(name)
    slot = action.slots.new(id_type="OBJECT", name=joined.name)
    channelbag = action.layers.new("Layer").strips.new(type="KEYFRAME").channelbag(slot, ensure=True)
    for rig in rigs:
        _copy_curves(_channelbag(rig), channelbag)
    assign_action(joined, action, slot)
    log.debug("joined %s into %s (%d bones)", ", ".join(rig.name for rig in rigs), joined.name, len(seen))
    return joined


def _channelbag(rig: bpy.types.Object) -> bpy.types.ActionChannelbag:
    """The channels of ``rig``'s active action for its assigned slot."""
    animation = rig.animation_data
    bag = channelbag_of(animation.action, animation.action_slot)
    if bag is None:
        raise JoinError(f"{rig.name}: its action {animation.action.name} holds no keys for its slot")
    return bag


def _copy_curves(source: bpy.types.ActionChannelbag, target: bpy.types.ActionChannelbag) -> None:
    """Every F-curve of ``source`` into ``target``, with its group's name and its keys, in bulk."""
    groups: dict[str, bpy.types.ActionGroup] = {}
    for fcurve in source.fcurves:
        count = len(fcurve.keyframe_points)
        copy = target.fcurves.new(fcurve.data_path, index=fcurve.array_index)
        copy.keyframe_points.add(count)
        for member in KEY_VECTORS:
            values = np.empty(2 * count, dtype=np.float32)
            fcurve.keyframe_points.foreach_get(member, values)
            copy.keyframe_points.foreach_set(member, values)
        for member in KEY_ENUMS:
            values = np.empty(count, dtype=np.int32)
            fcurve.keyframe_points.foreach_get(member, values)
            copy.keyframe_points.foreach_set(member, values)
        copy.extrapolation = fcurve.extrapolation
        if fcurve.group is not None:
            group = groups.get(fcurve.group.name) or target.groups.new(fcurve.group.name)
            groups[fcurve.group.name] = group
            copy.group = group
        copy.update()
