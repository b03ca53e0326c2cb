"""A capture as a new Action on a hand rig: pose-bone quaternions written in bulk through slotted actions.

Each of the 16 bones (``skeleton.blender_bone_names(result.hand)``) gets four ``rotation_quaternion`` F-curves
holding ``bone_space.pose_quaternions`` (global → parent-local → the bone's rest axes, continuous in time);
with root motion the hand bone also gets three ``location`` curves that put its head at ``root_cam``. Keys sit on
Blender frames ``frame_offset + (frame_index − frame_index[0])``: one Blender frame per source frame, so the
scene's rate should be the source's (``apply.apply_capture`` sets it), and linear between keys. A variable-rate
capture (``frame_time`` set) is keyed at its times instead, ``frame_offset + (frame_time − frame_time[0]) · fps``:
between whole frames where the footage was.

The Action is always new, with one slot for the rig's object, a layer, a keyframe strip and its channelbag
(Blender 4.4+ / 5.x); keys go in with ``keyframe_points.add`` and ``foreach_set``, never one by one. The rig's
previous action keeps its keys; it gets a fake user when the rig was its only user, so that saving the file
does not drop it.
"""

from __future__ import annotations

import logging

import bpy
import numpy as np

from ..core import bone_space
from ..core.capture_result import CaptureResult
from ..core.errors import HandMocapError
from ..core.skeleton import blender_bone_names
from .writable import refuse_unwritable

log = logging.getLogger(__name__)

LINEAR = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
"""The integer ``foreach_set('interpolation', …)`` takes for ``'LINEAR'``."""


class KeyframeError(HandMocapError, ValueError):
    """A capture cannot be written onto a rig: missing bones, non-finite values, no root positions, an NLA in tweak
    mode, or frames outside a scene's range."""


def rotation_path(bone_name: str) -> str:
    """The data path of a pose bone's ``rotation_quaternion`` (the name escaped: ``"`` and ``\\`` are legal in it)."""
    return f'pose.bones["{bpy.utils.escape_identifier(bone_name)}"].rotation_quaternion'


def location_path(bone_name: str) -> str:
    """The data path of a pose bone's ``location`` (the name escaped, as in ``rotation_path``)."""
    return f'pose.bones["{bpy.utils.escape_identifier(bone_name)}"].location'


def capture_frames(result: CaptureResult, frame_offset: int = 1) -> np.ndarray:
    """``(T,)`` Blender frame of each capture entry: ``frame_offset + frame_index − frame_index[0]``, or for a
    variable-rate capture ``frame_offset + (frame_time − frame_time[0]) · fps`` (not whole numbers)."""
    if result.frame_time is not None:
        return frame_offset + (result.frame_time - result.frame_time[0]) * result.fps
    return frame_offset + (result.frame_index - result.frame_index[0]).astype(np.float64)


def rest_axes(rig: bpy.types.Object, bone_names: tuple[str, ...]) -> np.ndarray:
    """``(16, 3, 3)`` armature-space rest rotation of the named bones (``Bone.matrix_local``)."""
    return np.array([np.array(rig.data.bones[name].matrix_local.to_3x3()) for name in bone_names])


def write_capture_action(
    rig: bpy.types.Object, result: CaptureResult, name: str, frame_offset: int = 1, root_motion: bool = False
) -> bpy.types.Action:
    """Write ``result`` as a new Action named ``name`` and assign it to ``rig`` (module docstring).

    Args:
        rig: an armature with the 16 bones of ``result.hand`` (``rig.build_hand_rig``'s, or any with those
            names and the armature axes of ``core.bone_space``), its NLA not in tweak mode.
        result: the capture; ``root_cam`` is needed for ``root_motion``.
        name: the Action's name (Blender adds ``.001`` … when taken).
        frame_offset: the Blender frame of the first entry.
        root_motion: key the hand bone's location from ``root_cam`` (metres, camera axes); otherwise the
            wrist stays at its rest position.

    Returns:
        The new Action, assigned with its slot. On failure no Action is created and the rig is unchanged.
    """
    bone_names = blender_bone_names(result.hand)
    _check(rig, result, bone_names, root_motion)
    axes = rest_axes(rig, bone_names)
    frames = capture_frames(result, frame_offset)
    quats = bone_space.pose_quaternions(result.quat_global, axes)
    # (data path, array index, bone: the channel group, as Blender's own keying groups them, values)
    channels = [
        (rotation_path(bone), index, bone, quats[:, column, index])
        for column, bone in enumerate(bone_names)
        for index in range(4)
    ]
    if root_motion:
        head = np.array(rig.data.bones[bone_names[0]].head_local)
        location = bone_space.pose_locations(result.root_cam, head, axes[0])
        channels += [(location_path(bone_names[0]), index, bone_names[0], location[:, index]) for index in range(3)]

    action = bpy.data.actions.new(name)
    try:
        slot = action.slots.new(id_type="OBJECT", name=rig.name)
        # bpy_extras.anim_utils.action_ensure_channelbag_for_slot does this from 5.0 on; 4.4 and 4.5 lack it.
        strip = action.layers.new("Layer").strips.new(type="KEYFRAME")
        channelbag = strip.channelbag(slot, ensure=True)
        groups = {bone: channelbag.groups.new(bone) for bone in bone_names}
        for data_path, index, bone, values in channels:
            write_fcurve(channelbag, data_path, index, frames, values).group = groups[bone]
        assign_action(rig, action, slot)
    except BaseException:
        bpy.data.actions.remove(action)
        raise
    for bone in bone_names:
        rig.pose.bones[bone].rotation_mode = "QUATERNION"
    log.debug("wrote %s: %d frames on %d curves", action.name, len(frames), len(channels))
    return action


def write_fcurve(
    channelbag: bpy.types.ActionChannelbag, data_path: str, index: int, frames: np.ndarray, values: np.ndarray
) -> bpy.types.FCurve:
    """A new F-curve with one linear key per frame, written in bulk.

    Args:
        channelbag: where the curve goes.
        data_path, index: the animated property and its array index.
        frames: ``(T,)`` Blender frames, increasing.
        values: ``(T,)`` the property's values.
    """
    fcurve = channelbag.fcurves.new(data_path, index=index)
    fcurve.keyframe_points.add(len(frames))
    fcurve.keyframe_points.foreach_set("interpolation", np.full(len(frames), LINEAR, dtype=np.int32))
    set_keys(fcurve, frames, values)
    return fcurve


def set_keys(fcurve: bpy.types.FCurve, frames: np.ndarray, values: np.ndarray) -> None:
    """Move the ``(T,)`` keys of ``fcurve`` to ``frames`` and ``values`` (``(T,)`` each), in bulk."""
    co = np.empty(2 * len(frames), dtype=np.float32)
    co[0::2], co[1::2] = frames, values
    fcurve.keyframe_points.foreach_set("co", co)
    fcurve.update()


def _check(rig: bpy.types.Object, result: CaptureResult, bone_names: tuple[str, ...], root_motion: bool) -> None:
    label = result.source or "capture"
    if rig.type != "ARMATURE":
        raise KeyframeError(f"{rig.name} is a {rig.type.lower()}, not an armature")
    missing = [bone for bone in bone_names if bone not in rig.data.bones]
    if missing:
        raise KeyframeError(f"{rig.name} lacks the {result.hand}-hand bones {', '.join(missing)}")
    refuse_unwritable(rig, KeyframeError)
    # A CaptureResult is checked when built; its arrays can still be changed in place afterwards.
    if not np.all(np.isfinite(result.quat_global)):
        raise KeyframeError(f"{label}: quat_global has non-finite values")
    if root_motion:
        if result.root_cam is None:
            raise KeyframeError(f"{label}: root motion needs root_cam, which this capture lacks")
        if not np.all(np.isfinite(result.root_cam)):
            raise KeyframeError(f"{label}: root_cam has non-finite values")


def assign_action(rig: bpy.types.Object, action: bpy.types.Action, slot: bpy.types.ActionSlot) -> None:
    """Make ``action``/``slot`` the rig's active animation, keeping the one it replaces saved."""
    animation = rig.animation_data or rig.animation_data_create()
    previous = animation.action
    if previous is not None and previous.users == 1 and not previous.use_fake_user:
        previous.use_fake_user = True
        log.info("%s: kept action %s with a fake user", rig.name, previous.name)
    animation.action = action
    animation.action_slot = slot
