"""pytest inside Blender: the ``bpy`` module from PyPI, with Blender's user folder kept in the checkout; the
operator tests' fixtures (the add-on registered, a synthetic clip, a recorded window).

``BLENDER_USER_RESOURCES`` must be set before ``bpy`` is first imported, so it is set here, at collection.
Every test starts from an empty factory scene.
"""

from __future__ import annotations

import os
import types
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
