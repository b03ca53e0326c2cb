"""Where the Capture operator's animation goes: a target rig it cannot animate and a frame offset past Blender's last
frame are refused before the capture, the destination is the one chosen when the capture started, and disabling
the add-on stops a running capture."""

import threading

import bpy
import pytest

import addon
from addon.inference.report import CaptureCancelledError
from addon.ui import operators, worker
from blender_tests.capture_harness import (
    FRAMES,
    assert_animated_rig,
    modal_capture,
    reports_of,
    run_timers,
    scene_state,
)


def hand_rig():
    bpy.ops.handmocap.build_rig(hand="RIGHT")
    return bpy.context.view_layer.objects.active


def refused_before_capturing(settings, rig, monkeypatch):
    """The Capture operator's error onto ``rig``, checking that no capture ran and nothing changed."""
    settings.target, settings.target_rig = "EXISTING", rig
    before = scene_state()
    runs = []
    monkeypatch.setattr(worker.CaptureJob, "run", lambda job: runs.append(job))
    result, error = reports_of(bpy.ops.handmocap.capture)
    assert result == {"CANCELLED"} and runs == [] and scene_state() == before
    return error


def test_a_rig_deleted_from_the_scene_is_refused_before_the_capture(registered, clip, monkeypatch):
    registered.filepath = str(clip)
    rig = hand_rig()
    registered.target, registered.target_rig = "EXISTING", rig
    bpy.ops.object.delete()  # the viewport's delete: the settings' pointer keeps the rig alive, in no scene
    assert len(rig.users_scene) == 0
    assert "HandRig.R: not in scene 'Scene' (deleted?)" in refused_before_capturing(registered, rig, monkeypatch)


def test_a_rig_linked_from_a_library_is_refused_before_the_capture(registered, clip, monkeypatch, tmp_path):
    registered.filepath = str(clip)
    library = tmp_path / "rigs.blend"
    original = hand_rig()
    bpy.ops.wm.save_as_mainfile(filepath=str(library), copy=True)
    bpy.data.objects.remove(original)
    with bpy.data.libraries.load(str(library), link=True) as (_, linked):
        linked.objects = ["HandRig.R"]
    rig = linked.objects[0]
    bpy.context.scene.collection.objects.link(rig)
    assert rig.library is not None and not rig.is_editable
    error = refused_before_capturing(registered, rig, monkeypatch)
    assert f"HandRig.R: it is linked from {library}" in error and "make it local first" in error


def test_an_armature_without_the_hands_bones_is_refused_before_the_capture(registered, clip, monkeypatch):
    registered.filepath = str(clip)
    character = bpy.data.objects.new("Character", bpy.data.armatures.new("Character"))
    bpy.context.scene.collection.objects.link(character)
    error = refused_before_capturing(registered, character, monkeypatch)
    assert "Character lacks the right-hand bones hand.R, thumb.01.R" in error and "choose a hand rig" in error
    # A rig of the other hand: refused for the hand chosen, accepted when the capture decides the side.
    bpy.ops.handmocap.build_rig(hand="LEFT")
    left = bpy.context.view_layer.objects.active
    assert "HandRig.L lacks the right-hand bones hand.R" in refused_before_capturing(registered, left, monkeypatch)
    registered.hand = "AUTO"
    assert operators._Destination.chosen(bpy.context.scene).target == left


def test_a_frame_offset_past_blenders_last_frame_is_refused_before_the_capture(registered, clip, monkeypatch):
    registered.filepath = str(clip)
    last = bpy.types.Scene.bl_rna.properties["frame_end"].hard_max
    registered.frame_offset = last - FRAMES + 2  # the capture's last frame would be one past Blender's
    error = refused_before_capturing(registered, hand_rig(), monkeypatch)
    end = last + 1
    assert (
        f"frame offset {registered.frame_offset}: the capture would end on frame {end}, after Blender's last" in error
    )


@pytest.mark.parametrize("start, step", [(0, 1), (1, 2)])
def test_a_frame_offset_that_ends_on_blenders_last_frame_is_accepted(registered, clip, start, step):
    registered.filepath = str(clip)
    last = bpy.types.Scene.bl_rna.properties["frame_end"].hard_max
    registered.frame_start, registered.frame_step = start, step
    frames = len(range(start, FRAMES, step))
    registered.frame_offset = last - (frames - 1) * step
    assert bpy.ops.handmocap.capture() == {"FINISHED"}
    assert bpy.context.scene.frame_end == last


def test_a_target_deleted_during_the_capture_gets_nothing_and_no_new_rig_is_built(window_context):
    scene = window_context.scene
    rig = hand_rig()
    scene.handmocap.target, scene.handmocap.target_rig = "EXISTING", rig
    operator = modal_capture(window_context)
    bpy.data.objects.remove(rig)  # from another window, while the capture runs
    armatures = [obj.name for obj in bpy.data.objects if obj.type == "ARMATURE"]
    assert run_timers(operator, window_context) == {"CANCELLED"}
    assert operator.reports[-1] == ("ERROR", "the target rig was deleted during the capture; nothing was keyed")
    assert [obj.name for obj in bpy.data.objects if obj.type == "ARMATURE"] == armatures == []


def test_the_animation_goes_where_it_was_to_go_when_the_capture_started(window_context):
    scene = window_context.scene
    rig = hand_rig()
    settings = scene.handmocap
    settings.target, settings.target_rig, settings.frame_offset = "EXISTING", rig, 5
    operator = modal_capture(window_context)
    settings.target, settings.frame_offset = "NEW", 40  # changed while the capture runs
    assert run_timers(operator, window_context) == {"FINISHED"}
    assert_animated_rig(rig, FRAMES, first_frame=5)
    assert [obj for obj in bpy.data.objects if obj.type == "ARMATURE"] == [rig]


def test_disabling_the_add_on_stops_a_running_capture(window_context, monkeypatch):
    started = threading.Event()

    def until_cancelled(settings, should_cancel, **_):
        started.set()
        while not should_cancel():
            threading.Event().wait(0.01)
        raise CaptureCancelledError(f"{settings.input}: capture cancelled")

    monkeypatch.setattr(worker, "capture_take", until_cancelled)
    before = scene_state()
    operator = modal_capture(window_context)
    assert started.wait(30)
    addon.unregister()
    try:
        assert not operator._job.running and isinstance(operator._job.error, CaptureCancelledError)
        assert window_context.window_manager.calls[-2:] == [("event_timer_remove", "timer"), ("progress_end",)]
        assert window_context.workspace.calls[-1] == ("status_text_set", None)
    finally:
        addon.register()  # the fixture unregisters it again
    assert scene_state() == before
