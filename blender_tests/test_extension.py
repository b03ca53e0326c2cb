"""The extension shell: registration, poll messages, the operators on real footage, the capture worker's thread,
and the built linux-x64 zip installed into a clean user folder, enabled and run.

Captures use the shipped (possibly untrained) models on short synthetic clips: these tests check where the
animation goes and that failures leave nothing behind, not DetNet's accuracy.
"""

import shutil
import subprocess
import sys
import tomllib
import types
import zipfile
from pathlib import Path

import addon_utils
import bpy
import numpy as np
import pytest

import addon
import addon.ui
import build_addon
from addon.core.skeleton import blender_bone_names
from addon.inference.pipeline import CaptureSettings
from addon.inference.report import CaptureCancelledError
from addon.ui import operators, panels, retarget_ui, worker
from blender_tests.capture_harness import (
    FRAMES,
    assert_animated_rig,
    event,
    fcurve_keys,
    modal_capture,
    reports_of,
    run_timers,
    scene_state,
    user_animation,
)
from tests.media import synthetic_frames, write_image_folder

CLASS_NAMES = (
    "HandMocapPreferences",
    "HANDMOCAP_PG_settings",
    "HANDMOCAP_OT_capture",
    "HANDMOCAP_OT_build_rig",
    "VIEW3D_PT_handmocap_capture",
    "VIEW3D_PT_handmocap_rig",
    "VIEW3D_PT_handmocap_retarget",
)
INSTALLED = "bl_ext.user_default.handmocap"


def registered_classes(package="addon"):
    """Names of the extension's classes (those of ``package``'s ``ui``) that Blender has registered."""
    return {cls.__name__ for cls in sys.modules[f"{package}.ui"].classes if cls.is_registered}


def has_scene_settings():
    return "handmocap" in bpy.types.Scene.bl_rna.properties


def test_register_and_unregister_twice():
    assert not registered_classes() and not has_scene_settings()
    for _ in range(2):
        addon.register()
        assert registered_classes() == set(CLASS_NAMES) and has_scene_settings()
        settings = bpy.context.scene.handmocap
        defaults = (settings.source_type, settings.hand, settings.target, settings.frame_offset)
        assert defaults == ("FILE", "RIGHT", "NEW", 1)
        addon.unregister()
        assert not registered_classes() and not has_scene_settings()


def test_poll_messages_say_why_a_button_is_disabled(registered):
    settings = registered
    expectations = [
        ("FILE", "Choose a video file"),
        ("FOLDER", "Choose an image folder"),
        ("CLIP", "Choose a Movie Clip"),
    ]
    for source_type, message in expectations:
        settings.source_type = source_type
        assert not bpy.ops.handmocap.capture.poll()
        with pytest.raises(RuntimeError, match=message):
            bpy.ops.handmocap.capture()
    settings.source_type, settings.filepath, settings.target = "FILE", "/takes/take.mp4", "EXISTING"
    with pytest.raises(RuntimeError, match="Choose the armature"):
        bpy.ops.handmocap.capture()
    settings.target = "NEW"
    assert bpy.ops.handmocap.capture.poll()
    # A path relative to the .blend (//) in a file never saved: there is nothing it is relative to yet.
    settings.filepath = "//take.mp4"
    with pytest.raises(RuntimeError, match=r"//take\.mp4 is relative to the \.blend file, which is not saved yet"):
        bpy.ops.handmocap.capture()

    mesh = bpy.data.objects.new("mesh", bpy.data.meshes.new("mesh"))
    bpy.context.scene.collection.objects.link(mesh)
    bpy.context.view_layer.objects.active = mesh
    bpy.ops.object.mode_set(mode="EDIT")
    for operator in (bpy.ops.handmocap.capture, bpy.ops.handmocap.build_rig):
        with pytest.raises(RuntimeError, match="Switch to Object Mode"):
            operator()


def test_build_rig_makes_an_unanimated_rig_of_the_chosen_hand(registered):
    assert bpy.ops.handmocap.build_rig(hand="LEFT") == {"FINISHED"}
    rig = bpy.context.view_layer.objects.active
    assert rig.name == "HandRig.L" and rig.type == "ARMATURE" and rig.select_get()
    assert [bone.name for bone in rig.data.bones] == list(blender_bone_names("left"))
    assert rig.animation_data is None and not bpy.data.actions


def test_build_rig_reports_the_rig_in_one_short_line(registered):
    operator = types.SimpleNamespace(hand="LEFT", reports=[])
    operator.report = lambda level, message: operator.reports.append((*level, message))
    assert operators.HANDMOCAP_OT_build_rig.execute(operator, bpy.context) == {"FINISHED"}
    assert operator.reports == [("INFO", "Built HandRig.L (left hand)")]


def test_a_capture_without_a_window_writes_its_progress_to_stderr(registered, clip, capfd):
    registered.filepath = str(clip)
    assert bpy.app.background and bpy.ops.handmocap.capture() == {"FINISHED"}
    lines = [line for line in capfd.readouterr().err.splitlines() if line.startswith("HandMocap: captured")]
    assert lines[0] == f"HandMocap: captured 1/{FRAMES} frames"
    assert lines[-1].startswith(f"HandMocap: captured {FRAMES}/{FRAMES} frames (") and lines[-1].endswith(" fps)")


def test_capture_builds_and_animates_a_new_rig_and_keeps_the_users_keys(registered, clip):
    settings = registered
    settings.filepath, settings.hand, settings.crop_views = str(clip), "LEFT", "3"
    cube = user_animation()
    cube_keys = fcurve_keys(cube.animation_data.action)

    scene = bpy.context.scene
    scene.cursor.location = (0.4, -1.2, 0.3)  # where Blender adds objects, and the new rig's wrist goes

    # As the panel's button calls it; without a window Blender runs execute(), which does the whole capture.
    assert bpy.ops.handmocap.capture("INVOKE_DEFAULT") == {"FINISHED"}
    rig = bpy.context.view_layer.objects.active
    assert rig.select_get() and rig.name == "HandRig.L" and rig.users_collection[0].name == "wave"
    scene.frame_set(scene.frame_start)
    assert np.allclose(rig.matrix_world @ rig.pose.bones["hand.L"].head, scene.cursor.location, atol=1e-5)
    assert assert_animated_rig(rig, FRAMES, hand="left").name == "wave"
    assert fcurve_keys(cube.animation_data.action) == cube_keys


@pytest.mark.parametrize("source_type", ["FILE", "FOLDER", "CLIP"])
def test_capture_reads_each_kind_of_source_onto_an_existing_rig(registered, clip, tmp_path, source_type):
    settings = registered
    settings.source_type = source_type
    if source_type == "FILE":
        settings.filepath = str(clip)
    elif source_type == "FOLDER":
        settings.directory = str(write_image_folder(tmp_path / "frames", synthetic_frames(FRAMES)))
    else:
        settings.clip = bpy.data.movieclips.load(str(clip))
    settings.frame_start, settings.frame_end, settings.frame_offset = 1, FRAMES, 10
    bpy.ops.handmocap.build_rig(hand="RIGHT")
    rig = bpy.context.view_layer.objects.active
    rig.animation_data_create().action = old = bpy.data.actions.new("Posed")
    settings.target, settings.target_rig = "EXISTING", rig

    assert bpy.ops.handmocap.capture() == {"FINISHED"}
    assert bpy.context.view_layer.objects.active == rig
    action = assert_animated_rig(rig, FRAMES - 1, first_frame=10)
    assert action.name == ("frames" if source_type == "FOLDER" else "wave") and old.use_fake_user
    assert sorted(obj.name for obj in bpy.data.objects if obj.type == "ARMATURE") == ["HandRig.R"]
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == (10, 10 + FRAMES - 2)
    # An image folder plays at the scene's rate (24 fps in the factory scene); the video at its own 25.
    expected_fps = 24.0 if source_type == "FOLDER" else 25.0
    assert scene.render.fps / scene.render.fps_base == pytest.approx(expected_fps)


def test_a_cancelled_capture_leaves_the_scene_as_it_was(registered, clip, monkeypatch):
    settings = registered
    settings.filepath = str(clip)
    user_animation()
    before = scene_state()
    checks = []

    def cancel_after_two_frames(job):
        checks.append(job.done)
        return job.done >= 2

    monkeypatch.setattr(worker.CaptureJob, "should_cancel", cancel_after_two_frames)
    assert bpy.ops.handmocap.capture() == {"CANCELLED"}
    assert max(checks) == 2 and scene_state() == before


def test_a_failed_capture_leaves_the_scene_as_it_was(registered, clip, tmp_path):
    settings = registered
    user_animation()
    before = scene_state()

    settings.filepath = str(tmp_path / "missing.mp4")
    result, error = reports_of(bpy.ops.handmocap.capture)
    assert result == {"CANCELLED"} and "missing.mp4: no such file or folder" in error
    assert scene_state() == before

    # A target without the hand's bones (refused before the capture runs, test_capture_target.py).
    armature = bpy.data.objects.new("NotAHand", bpy.data.armatures.new("NotAHand"))
    bpy.context.scene.collection.objects.link(armature)
    before = scene_state()
    settings.filepath, settings.target, settings.target_rig = str(clip), "EXISTING", armature
    result, error = reports_of(bpy.ops.handmocap.capture)
    assert result == {"CANCELLED"} and "NotAHand lacks the right-hand bones" in error
    assert scene_state() == before


def test_a_rig_in_nla_tweak_mode_is_refused_before_the_capture_runs(registered, clip, monkeypatch):
    settings = registered
    bpy.ops.handmocap.build_rig(hand="RIGHT")
    rig = bpy.context.view_layer.objects.active
    rig.pose.bones["index.02.R"].keyframe_insert("rotation_quaternion", frame=1)
    animation = rig.animation_data
    animation.nla_tracks.new().strips.new("take", 1, animation.action)
    animation.action = None
    animation.use_tweak_mode = True  # the user is editing the strip: the rig's action is read-only
    settings.filepath, settings.target, settings.target_rig = str(clip), "EXISTING", rig
    before = scene_state()
    runs = []
    monkeypatch.setattr(worker.CaptureJob, "run", lambda job: runs.append(job))
    for call in (bpy.ops.handmocap.capture, lambda: bpy.ops.handmocap.capture("INVOKE_DEFAULT")):
        result, error = reports_of(call)
        assert result == {"CANCELLED"} and "HandRig.R: its NLA is in tweak mode" in error
    assert runs == [] and scene_state() == before and animation.use_tweak_mode


def test_frame_offset_cannot_go_below_the_first_frame_a_scene_can_have(registered):
    settings = registered
    settings.frame_offset = -3  # Blender clamps a scene's start at 0, so keys on −3 … would outrun its range
    assert settings.frame_offset == 0
    assert (
        settings.bl_rna.properties["frame_offset"].hard_min == bpy.types.Scene.bl_rna.properties["frame_start"].hard_min
    )


def test_capture_job_runs_in_a_thread_and_stops_when_cancelled(clip):
    finished = worker.CaptureJob(CaptureSettings(input=clip, threads=2))
    finished.start()
    finished.wait(timeout=120)
    assert not finished.running and finished.error is None
    assert finished.result.num_frames == FRAMES and (finished.done, finished.total) == (FRAMES, FRAMES)
    assert finished.hand_model is not None

    cancelled = worker.CaptureJob(CaptureSettings(input=clip, threads=2))
    cancelled.cancel()
    cancelled.start()
    cancelled.wait(timeout=120)
    assert isinstance(cancelled.error, CaptureCancelledError) and cancelled.result is None


class OperatorProperties:
    """What ``layout.operator`` returns: setting a property the operator lacks fails."""

    def __init__(self, rna_type):
        object.__setattr__(self, "rna_type", rna_type)

    def __setattr__(self, name, value):
        assert name in self.rna_type.properties, name
        assert value in self.rna_type.properties[name].enum_items, value


class RecordingLayout:
    """A stand-in for ``UILayout`` that checks each drawn property exists and records what was drawn."""

    def __init__(self, drawn):
        self.drawn = drawn

    def prop(self, data, name, **_options):
        assert name in data.bl_rna.properties, name
        self.drawn.append(name)

    def template_ID(self, data, name, **_options):  # noqa: N802  (Blender's name)
        self.prop(data, name)

    def operator(self, idname, **_options):
        module, name = idname.split(".")
        self.drawn.append(idname)
        return OperatorProperties(getattr(getattr(bpy.ops, module), name).get_rna_type())

    def template_list(self, _list_type, _list_id, data, name, active_data, active_name, **_options):
        self.prop(data, name)
        self.prop(active_data, active_name)

    def label(self, **_options):
        pass

    def row(self, **_options):
        return self

    column = row


def test_panels_draw_every_setting_of_each_source_and_target(registered):
    settings = registered
    drawn = []
    for source_type, target in (("FILE", "NEW"), ("FOLDER", "EXISTING"), ("CLIP", "NEW")):
        settings.source_type, settings.target = source_type, target
        for panel in (panels.VIEW3D_PT_handmocap_capture, panels.VIEW3D_PT_handmocap_rig):
            panel.draw(types.SimpleNamespace(layout=RecordingLayout(drawn)), bpy.context)
    assert set(drawn) == {*settings.bl_rna.properties.keys(), "handmocap.capture", "handmocap.build_rig"} - {
        "rna_type",
        "name",
    }


def test_retarget_panel_draws_every_setting_and_operator(registered):
    retarget = bpy.context.scene.handmocap_retarget
    drawn = []
    panels.VIEW3D_PT_handmocap_retarget.draw(types.SimpleNamespace(layout=RecordingLayout(drawn)), bpy.context)
    operators = {name for name in drawn if name.startswith("handmocap.")}
    assert operators == {cls.bl_idname for cls in retarget_ui.classes if issubclass(cls, bpy.types.Operator)}
    assert set(drawn) - operators == set(retarget.bl_rna.properties.keys()) - {"rna_type", "name", "map_name"}


def test_modal_capture_follows_timer_events_to_the_end(window_context):
    operator = modal_capture(window_context)
    assert operator.modal(window_context, event("MIDDLEMOUSE", "PRESS")) == {"PASS_THROUGH"}
    assert operator.modal(window_context, event("A", "PRESS")) == {"RUNNING_MODAL"}

    assert run_timers(operator, window_context) == {"FINISHED"}
    assert operator.reports[-1][0] == "INFO"
    calls = window_context.window_manager.calls
    assert [call[0] for call in calls[-2:]] == ["event_timer_remove", "progress_end"]
    assert all(0.0 <= call[1] <= 1.0 for call in calls if call[0] == "progress_update")
    assert window_context.workspace.calls[-1] == ("status_text_set", None)
    assert_animated_rig(bpy.context.view_layer.objects.active, FRAMES)


def test_modal_capture_stops_on_esc_or_when_blender_cancels_it(window_context):
    user_animation()
    before = scene_state()

    pressed = modal_capture(window_context)
    assert pressed.modal(window_context, event("ESC", "PRESS")) == {"RUNNING_MODAL"}
    assert run_timers(pressed, window_context) == {"CANCELLED"}
    assert pressed.reports[-1] == ("WARNING", "Capture cancelled; the scene is unchanged")

    closed = modal_capture(window_context)  # a file is loaded or the window closes
    closed.cancel(window_context)
    assert not closed._job.running and isinstance(closed._job.error, CaptureCancelledError)
    assert window_context.window_manager.calls[-2:] == [("event_timer_remove", "timer"), ("progress_end",)]
    assert scene_state() == before


@pytest.fixture(scope="module")
def extension_zip(tmp_path_factory):
    """The linux-x64 zip of the running Blender's line (its Python's), built once per session by build_addon.py
    (wheels from its cache)."""
    folder = tmp_path_factory.mktemp("extension")
    line = running_line()
    zips = build_addon.build(
        platforms=("linux-x64",), output_dir=folder / "dist", build_dir=folder / "build", lines=(line,)
    )
    return zips["linux-x64", line.python]


def running_line():
    """The ``build_addon.PythonLine`` of this Blender: the one of its Python."""
    python = f"{sys.version_info.major}.{sys.version_info.minor}"
    return next(line for line in build_addon.PYTHON_LINES if line.python == python)


@pytest.fixture
def clean_user_extensions():
    """The user folder's extensions without HandMocap or any installed wheel, before and after the test."""
    root = Path(bpy.utils.user_resource("EXTENSIONS"))

    def clear():
        for path in (root / "user_default" / "handmocap", root / ".local"):
            shutil.rmtree(path, ignore_errors=True)

    clear()
    yield root
    addon_utils.disable(INSTALLED, default_set=True)
    clear()


def test_built_zip_carries_only_its_platforms_wheels(extension_zip):
    with zipfile.ZipFile(extension_zip) as archive:
        names = archive.namelist()
        manifest = tomllib.loads(archive.read("blender_manifest.toml").decode("utf-8"))
    wheels = sorted(Path(name).name for name in names if name.startswith("wheels/") and name != "wheels/")
    # onnxruntime for this line's Python only (3.11: Blender 4.4-5.0, 3.13: 5.1), OpenCV's abi3 wheel.
    line = running_line()
    assert [wheel.split("-")[0] for wheel in wheels] == ["onnxruntime", "opencv_contrib_python_headless"]
    assert [wheel.split("-")[2] for wheel in wheels] == [f"cp{line.python.replace('.', '')}", "cp37"]
    assert all("manylinux" in wheel for wheel in wheels)
    assert (manifest["blender_version_min"], manifest.get("blender_version_max")) == (
        line.blender_min,
        line.blender_max,
    )
    assert extension_zip.name == f"handmocap-{manifest['version']}-blender-{line.label}-linux_x64.zip"
    models = ("detnet.onnx", "detnet_int8.onnx", "iknet.onnx", "palm_detector.onnx")
    assert {"assets/hand_model.npz", *(f"assets/models/{name}" for name in models)} <= set(names)


def test_built_zip_installs_enables_and_captures_headless(extension_zip, clean_user_extensions, clip, tmp_path):
    result = bpy.ops.extensions.package_install_files(
        filepath=str(extension_zip), repo="user_default", enable_on_install=True
    )
    assert result == {"FINISHED"} and INSTALLED in bpy.context.preferences.addons
    assert sys.modules[INSTALLED].__file__ == str(clean_user_extensions / "user_default" / "handmocap" / "__init__.py")
    assert registered_classes(INSTALLED) == set(CLASS_NAMES)

    # The installed wheels work on their own: only they and numpy (Blender's) on the path.
    site_packages = next((clean_user_extensions / ".local" / "lib").glob("python3.*/site-packages"))
    model = clean_user_extensions / "user_default" / "handmocap" / "assets" / "models" / "iknet.onnx"
    script = (
        f"import sys; sys.path[:0] = [{str(site_packages)!r}, {str(Path(np.__file__).parents[1])!r}]\n"
        "import cv2, onnxruntime\n"
        f"assert cv2.__file__.startswith({str(site_packages)!r}), cv2.__file__\n"
        f"assert onnxruntime.__file__.startswith({str(site_packages)!r}), onnxruntime.__file__\n"
        f"session = onnxruntime.InferenceSession({str(model)!r}, providers=['CPUExecutionProvider'])\n"
        "print(cv2.__version__, onnxruntime.__version__, session.get_inputs()[0].shape)"
    )
    isolated = subprocess.run([sys.executable, "-I", "-S", "-c", script], capture_output=True, text=True, check=False)
    assert isolated.returncode == 0, isolated.stderr
    assert isolated.stdout.startswith("4.11.0 ")

    # A model folder without models fails with a message naming it; the scene stays as it was.
    preferences = bpy.context.preferences.addons[INSTALLED].preferences
    settings = bpy.context.scene.handmocap
    settings.filepath = str(clip)
    preferences.model_folder = str(tmp_path)
    before = scene_state()
    result, error = reports_of(bpy.ops.handmocap.capture)
    assert result == {"CANCELLED"} and "the model folder holds none of detnet.onnx" in error
    assert scene_state() == before

    # DetNet's precision: int8 unless the preferences say fp32.
    preferences.model_folder = ""
    assert preferences.precision == "INT8" and preferences.model_options().precision == "int8"
    preferences.precision = "FP32"
    assert preferences.model_options().precision == "fp32"
    preferences.precision = "INT8"

    # The installed extension captures the sample clip it ships (90 frames) onto a rig it builds.
    preferences.model_folder, preferences.threads = "", 2
    settings.filepath = str(clean_user_extensions / "user_default" / "handmocap" / "assets" / "samples" / "hand.mp4")
    assert bpy.ops.handmocap.build_rig() == {"FINISHED"}
    settings.target, settings.target_rig = "EXISTING", bpy.context.view_layer.objects.active
    assert bpy.ops.handmocap.capture() == {"FINISHED"}
    assert_animated_rig(settings.target_rig, 90)
