"""A capture as a new Action on a hand rig: pose-bone quaternions written in bulk through slotted actions.

Each of the 16 bones (``skeleton.blender_bone_names(result.hand)``) gets four ``rotation_quaternion`` F-curves
holding ``bone_space.pose_quaternions`` (global → parent-local → the bone's rest axes, continuous in time);
with root motion the hand bone also gets three ``location`` curves that put its head at ``root_cam``. Samples sit on
Blender frames ``frame_offset + (frame_index − frame_index[0])``: one Blender frame per source frame, so the
scene's rate should be the source's (``apply.apply_capture`` sets it). A variable-rate capture (``frame_time`` set)
is sampled at its times instead, ``frame_offset + (frame_time − frame_time[0]) · fps``: between whole frames where the
footage was. Which samples become keys is ``core.key_plan``'s: by default a linear key on every frame with a hand;
with ``KeySettings.reduce``, aligned Bézier keys, only those that keep each bone within the rotation tolerance and
the wrist within the location tolerance (``core.key_reduction``). Frames without a hand are never keyed: the curves
bridge them, and the Action's ``LOST_PROPERTY`` lists them as Blender frames ``[first, last, first, last, …]``
(``apply`` also marks them).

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
from ..core.key_plan import KeySettings, plan_keys
from ..core.skeleton import blender_bone_names
from ..inference.report import Report, log_report
from .writable import refuse_unwritable

log = logging.getLogger(__name__)

_KEYFRAME = bpy.types.Keyframe.bl_rna.properties
LINEAR = _KEYFRAME["interpolation"].enum_items["LINEAR"].value
"""The integer ``foreach_set('interpolation', …)`` takes for ``'LINEAR'``."""
BEZIER = _KEYFRAME["interpolation"].enum_items["BEZIER"].value
ALIGNED = _KEYFRAME["handle_left_type"].enum_items["ALIGNED"].value
"""The integer ``foreach_set('handle_left_type', …)`` takes for ``'ALIGNED'`` (one slope on both sides of a key)."""
LOST_PROPERTY = "handmocap_lost_frames"
"""The Action's custom property listing the bridged stretches without a hand, Blender frames ``[first, last, …]``."""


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
    rig: bpy.types.Object,
    result: CaptureResult,
    name: str,
    frame_offset: int = 1,
    root_motion: bool = False,
    keys: KeySettings | None = None,
    report: Report = log_report,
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
        keys: which samples become keys (``KeySettings()``: a linear key on every frame with a hand).
        report: gets one ``"INFO"`` line: the keys written and, reduced, how close they come; the bridged frames.

    Returns:
        The new Action, assigned with its slot. On failure no Action is created and the rig is unchanged.
    """
    bone_names = blender_bone_names(result.hand)
    _check(rig, result, bone_names, root_motion)
    axes = rest_axes(rig, bone_names)
    frames = capture_frames(result, frame_offset)
    quats = bone_space.pose_quaternions(result.quat_global, axes)
    location = None
    if root_motion:
        head = np.array(rig.data.bones[bone_names[0]].head_local)
        location = bone_space.pose_locations(result.root_cam, head, axes[0])
    plan = plan_keys(frames, quats, location, result.confidence, keys or KeySettings())
    # (data path, bone: the channel group, as Blender's own keying groups them, its keys)
    channels = [(rotation_path(bone), bone, plan.rotations[column]) for column, bone in enumerate(bone_names)]
    if plan.location is not None:
        channels.append((location_path(bone_names[0]), bone_names[0], plan.location))

    action = bpy.data.actions.new(name)
    try:
        slot = action.slots.new(id_type="OBJECT", name=rig.name)
        # bpy_extras.anim_utils.action_ensure_channelbag_for_slot does this from 5.0 on; 4.4 and 4.5 lack it.
        strip = action.layers.new("Layer").strips.new(type="KEYFRAME")
        channelbag = strip.channelbag(slot, ensure=True)
        groups = {bone: channelbag.groups.new(bone) for bone in bone_names}
        for data_path, bone, keys in channels:
            for index in range(keys.values.shape[1]):
                slopes = None if keys.slopes is None else keys.slopes[:, index]
                fcurve = write_fcurve(channelbag, data_path, index, frames[keys.samples], keys.values[:, index], slopes)
                fcurve.group = groups[bone]
        if plan.lost:
            action[LOST_PROPERTY] = [int(frames[sample]) for stretch in plan.lost for sample in stretch]
        assign_action(rig, action, slot)
    except BaseException:
        bpy.data.actions.remove(action)
        raise
    for bone in bone_names:
        rig.pose.bones[bone].rotation_mode = "QUATERNION"
    report("INFO", f"{action.name}: {plan.summary()}")
    return action


def write_fcurve(
    channelbag: bpy.types.ActionChannelbag,
    data_path: str,
    index: int,
    frames: np.ndarray,
    values: np.ndarray,
    slopes: np.ndarray | None = None,
) -> bpy.types.FCurve:
    """A new F-curve with a key on each frame given, written in bulk.

    Args:
        channelbag: where the curve goes.
        data_path, index: the animated property and its array index.
        frames: ``(K,)`` Blender frames, increasing.
        values: ``(K,)`` the property's values.
        slopes: ``(K,)`` value per frame at each key for aligned Bézier keys, whose handles lie along the slope a third
            of the way to the neighbouring keys (``core.key_reduction``'s curves); ``None`` for linear keys.
    """
    count = len(frames)
    fcurve = channelbag.fcurves.new(data_path, index=index)
    fcurve.keyframe_points.add(count)
    points = fcurve.keyframe_points
    if slopes is None:
        points.foreach_set("interpolation", np.full(count, LINEAR, dtype=np.int32))
    else:
        points.foreach_set("interpolation", np.full(count, BEZIER, dtype=np.int32))
        for side in ("handle_left_type", "handle_right_type"):
            points.foreach_set(side, np.full(count, ALIGNED, dtype=np.int32))
        before = after = np.full(count, 1.0 / 3.0)
        if count > 1:
            gaps = np.diff(frames) / 3.0
            before, after = np.concatenate((gaps[:1], gaps)), np.concatenate((gaps, gaps[-1:]))
        points.foreach_set("handle_left", _pairs(frames - before, values - slopes * before))
        points.foreach_set("handle_right", _pairs(frames + after, values + slopes * after))
    set_keys(fcurve, frames, values)
    return fcurve


def _pairs(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``[x0, y0, x1, y1, …]`` as float32, the layout ``foreach_set`` takes for 2D keyframe coordinates."""
    flat = np.empty(2 * len(x), dtype=np.float32)
    flat[0::2], flat[1::2] = x, y
    return flat


def set_keys(fcurve: bpy.types.FCurve, frames: np.ndarray, values: np.ndarray) -> None:
    """Move the ``(T,)`` keys of ``fcurve`` to ``frames`` and ``values`` (``(T,)`` each), in bulk."""
    fcurve.keyframe_points.foreach_set("co", _pairs(frames, values))
    fcurve.update()


def check_hand_bones(rig: bpy.types.Object, hands: tuple[str, ...]) -> None:
    """Raise ``KeyframeError`` unless ``rig`` is an armature with the 16 bones of one of ``hands`` (``"right"``,
    ``"left"``): a capture, whose side may be decided only when it runs, keys nothing else."""
    if rig.type != "ARMATURE":
        raise KeyframeError(f"{rig.name} is a {rig.type.lower()}, not an armature")
    missing = {hand: [bone for bone in blender_bone_names(hand) if bone not in rig.data.bones] for hand in hands}
    if all(missing.values()):
        hand = min(hands, key=lambda side: len(missing[side]))
        raise KeyframeError(
            f"{rig.name} lacks the {hand}-hand bones {', '.join(missing[hand])}; "
            "choose a hand rig (Build Rig or a capture makes one)"
        )


def _check(rig: bpy.types.Object, result: CaptureResult, bone_names: tuple[str, ...], root_motion: bool) -> None:
    label = result.source or "capture"
    check_hand_bones(rig, (result.hand,))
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
