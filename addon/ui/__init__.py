"""Blender's view of the extension: the scene settings, preferences, operators and sidebar panels.

``register()`` and ``unregister()`` are the extension's (``addon/__init__.py`` delegates to them); classes are
registered in the order below and unregistered in reverse, and ``Scene.handmocap`` exists exactly while they are.
The retargeting UI (``retarget_ui``, with ``Scene.handmocap_retarget``) registers before the panels that draw it.
"""

from __future__ import annotations

import bpy

from . import retarget_ui
from .operators import HANDMOCAP_OT_build_rig, HANDMOCAP_OT_capture, stop_running_captures
from .panels import VIEW3D_PT_handmocap_capture, VIEW3D_PT_handmocap_retarget, VIEW3D_PT_handmocap_rig
from .preferences import HandMocapPreferences
from .properties import HANDMOCAP_PG_settings

classes = (
    HandMocapPreferences,
    HANDMOCAP_PG_settings,
    HANDMOCAP_OT_capture,
    HANDMOCAP_OT_build_rig,
    VIEW3D_PT_handmocap_capture,
    VIEW3D_PT_handmocap_rig,
    VIEW3D_PT_handmocap_retarget,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register() -> None:
    """Register the retargeting UI and the classes, then add ``Scene.handmocap``."""
    retarget_ui.register()
    _register_classes()
    bpy.types.Scene.handmocap = bpy.props.PointerProperty(type=HANDMOCAP_PG_settings)


def unregister() -> None:
    """Stop running captures, remove ``Scene.handmocap``, unregister the classes in reverse order, then the
    retargeting UI."""
    stop_running_captures()
    del bpy.types.Scene.handmocap
    _unregister_classes()
    retarget_ui.unregister()
