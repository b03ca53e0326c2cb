"""What the operator tests share: the scene's state, operator calls and their reports, the capture's keys, and a
modal Capture stepped through events in a recorded window (headless Blender never runs modal operators)."""

import types

import bpy
import numpy as np
from bpy_extras import anim_utils

from addon.blender.keyframes import LOST_PROPERTY
from addon.core.skeleton import blender_bone_names
from addon.ui import operators

FRAMES = 5
"""Frames of the synthetic clip the operator tests capture (``conftest.clip``)."""


def fcurve_keys(action):
    """``{(slot, data_path, index): [(frame, value), ...]}`` of every F-curve of ``action``."""
    keys = {}
    for slot in action.slots:
        channelbag = anim_utils.action_get_channelbag_for_slot(action, slot)
        for fcurve in channelbag.fcurves if channelbag else ():
            co = np.empty(2 * len(fcurve.keyframe_points), dtype=np.float32)
            fcurve.keyframe_points.foreach_get("co", co)
            keys[slot.identifier, fcurve.data_path, fcurve.array_index] = co.reshape(-1, 2).tolist()
    return keys


def scene_state():
    """What a failed or cancelled capture must leave as it was."""
    scene = bpy.context.scene
    return {
        "objects": sorted((obj.name, obj.type) for obj in bpy.data.objects),
        "collections": sorted(collection.name for collection in bpy.data.collections),
        "armatures": sorted(armature.name for armature in bpy.data.armatures),
        "actions": {action.name: fcurve_keys(action) for action in bpy.data.actions},
        "assigned": {obj.name: obj.animation_data.action.name for obj in bpy.data.objects if obj.animation_data},
        "scene": (scene.frame_start, scene.frame_end, scene.render.fps, scene.render.fps_base),
    }


def user_animation():
    """An object with keys of the user's own, so that "unchanged" has something to compare."""
    cube = bpy.data.objects.new("Cube", None)
    bpy.context.scene.collection.objects.link(cube)
    for frame, x in ((1, 0.0), (12, 2.5)):
        cube.location.x = x
        cube.keyframe_insert("location", index=0, frame=frame)
    return cube


def reports_of(operator_call):
    """Run an operator call and return ``(result, error text)``; Blender raises on an ERROR report."""
    try:
        return operator_call(), ""
    except RuntimeError as error:
        return {"CANCELLED"}, str(error)


def assert_animated_rig(rig, frames, hand="right", first_frame=1):
    """``rig``'s action keys every bone of ``hand`` within the capture's ``frames`` from ``first_frame``: from the first
    frame with a hand, never on one without (the Action's ``LOST_PROPERTY``), and on every other frame unless its keys
    are reduced (Bézier: the panel's default)."""
    assert rig.type == "ARMATURE"
    action = rig.animation_data.action
    keys = fcurve_keys(action)
    rotations = {path: values for (_, path, _), values in keys.items() if path.endswith("rotation_quaternion")}
    assert {path.split('"')[1] for path in rotations} == set(blender_bone_names(hand))
    bounds = list(action.get(LOST_PROPERTY, []))
    lost = {frame for first, last in zip(bounds[0::2], bounds[1::2], strict=True) for frame in range(first, last + 1)}
    seen = sorted(set(range(first_frame, first_frame + frames)) - lost)
    reduced = all(
        point.interpolation == "BEZIER"
        for bag in channelbags(action)
        for curve in bag.fcurves
        for point in curve.keyframe_points
    )
    for values in rotations.values():
        keyed = [frame for frame, _ in values]
        assert keyed[0] == seen[0] and set(keyed) <= set(seen) and keyed == sorted(set(keyed))
        assert reduced or keyed == seen
    return action


def channelbags(action):
    return [bag for layer in action.layers for strip in layer.strips for bag in strip.channelbags]


class Recorder:
    """Records every method call made on it: a stand-in for the window manager and the workspace. A timer it is
    asked for is the string ``"timer"``."""

    def __init__(self):
        self.calls = []

    def __getattr__(self, name):
        return lambda *args, **_: self.calls.append((name, *args)) or ("timer" if name == "event_timer_add" else None)


def modal_capture(context):
    """``HANDMOCAP_OT_capture``'s methods bound to a plain object and ``invoke()``d in ``context``: Blender without
    a window runs ``execute()`` instead and never calls ``modal()``, so the test steps it through timer and key
    events. The scene's settings name the footage."""
    operator = types.SimpleNamespace(reports=[])
    for name in ("invoke", "modal", "cancel", "_new_job", "_show_progress", "_end_modal", "_finish"):
        setattr(operator, name, types.MethodType(vars(operators.HANDMOCAP_OT_capture)[name], operator))
    operator.report = lambda level, message: operator.reports.append((*level, message))
    assert operator.invoke(context, event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}
    return operator


def event(event_type, value="NOTHING"):
    return types.SimpleNamespace(type=event_type, value=value)


def run_timers(operator, context):
    while (outcome := operator.modal(context, event("TIMER"))) == {"RUNNING_MODAL"}:
        operator._job.wait(0.05)
    return outcome
