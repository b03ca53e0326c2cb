"""Blender's view of the extension: the scene settings, preferences, operators and sidebar panels.

``register()`` and ``unregister()`` are the extension's (``addon/__init__.py`` delegates to them); classes are
registered in the order below and unregistered in reverse, and ``Scene.handmocap`` exists exactly while they are.
"""

from __future__ import annotations

import bpy

from .operators import HANDMOCAP_OT_build_rig, HANDMOCAP_OT_capture
from .panels import VIEW3D_PT_handmocap_capture, VIEW3D_PT_handmocap_rig
from .preferences import HandMocapPreferences
from .properties import HANDMOCAP_PG_settings

classes = (
    HandMocapPreferences,
    HANDMOCAP_PG_settings,
    HANDMOCAP_OT_capture,
    HANDMOCAP_OT_build_rig,
    VIEW3D_PT_handmocap_capture,
    VIEW3D_PT_handmocap_rig,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register() -> None:
    """Register the classes, then add ``Scene.handmocap``."""
    _register_classes()
    bpy.types.Scene.handmocap = bpy.props.PointerProperty(type=HANDMOCAP_PG_settings)


def unregister() -> None:
    """Remove ``Scene.handmocap``, then unregister the classes in reverse order."""
    del bpy.types.Scene.handmocap
    _unregister_classes()
