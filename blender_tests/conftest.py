"""pytest inside Blender: the ``bpy`` module from PyPI, with Blender's user folder kept in the checkout; the
operator tests' fixtures (the add-on registered, a synthetic clip, a recorded window) and the retargeting tests'
generated Rigify rig.

``BLENDER_USER_RESOURCES`` must be set before ``bpy`` is first imported, so it is set here, at collection.
Every test starts from an empty factory scene.
"""

from __future__ import annotations

import os
import types
from collections.abc import Iterator
from pathlib import Path

import pytest

_USER_RESOURCES = Path(__file__).resolve().parents[1] / ".blender_user"
_USER_RESOURCES.mkdir(exist_ok=True)
os.environ["BLENDER_USER_RESOURCES"] = str(_USER_RESOURCES)

import bpy  # noqa: E402  (must follow the environment variable)

import addon  # noqa: E402
from blender_tests.capture_harness import FRAMES, Recorder  # noqa: E402
from tests.media import synthetic_frames, write_video  # noqa: E402


@pytest.fixture(autouse=True)
def factory_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield
    bpy.ops.wm.read_factory_settings(use_empty=True)


@pytest.fixture
def registered():
    """The checkout's ``addon`` package registered directly, as Blender would on enabling it."""
    addon.register()
    yield bpy.context.scene.handmocap
    addon.unregister()


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    return write_video(tmp_path_factory.mktemp("footage") / "wave.mp4", synthetic_frames(FRAMES), fps=25.0)


@pytest.fixture
def window_context(registered, clip):
    """What the modal capture reads of its context: the real scene (its footage the clip), a recording window
    manager and workspace."""
    registered.filepath = str(clip)
    context = bpy.context
    return types.SimpleNamespace(
        scene=context.scene,
        view_layer=context.view_layer,
        selected_objects=[],
        preferences=context.preferences,
        window=None,
        window_manager=Recorder(),
        workspace=Recorder(),
    )


@pytest.fixture
def generated_rigify_rig(monkeypatch: pytest.MonkeyPatch) -> Iterator[bpy.types.Object]:
    """The rig Rigify generates from its human metarig (``hand_fk.R``/``hand_ik.R``, no ``hand.R``; its arms in IK),
    turned and scaled; the metarig is removed. The rig's UI script registers operator and panel classes, unregistered
    again afterwards (bpy 4.5 hangs at exit while a Python operator class is registered)."""
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    metarig = bpy.context.active_object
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
