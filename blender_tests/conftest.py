"""pytest inside Blender: the ``bpy`` module from PyPI, with Blender's user folder kept in the checkout.

``BLENDER_USER_RESOURCES`` must be set before ``bpy`` is first imported, so it is set here, at collection.
Every test starts from an empty factory scene.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

_USER_RESOURCES = Path(__file__).resolve().parents[1] / ".blender_user"
_USER_RESOURCES.mkdir(exist_ok=True)
os.environ["BLENDER_USER_RESOURCES"] = str(_USER_RESOURCES)

import bpy  # noqa: E402  (must follow the environment variable)


@pytest.fixture(autouse=True)
def factory_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield
    bpy.ops.wm.read_factory_settings(use_empty=True)
