"""The one state in which Blender refuses to set an object's action: its NLA in tweak mode."""

from __future__ import annotations

import bpy

from ..core.errors import HandMocapError


def refuse_tweak_mode(target: bpy.types.Object, error: type[HandMocapError]) -> None:
    """Raise ``error`` naming ``target`` when its NLA is in tweak mode (``animation_data.action`` is read-only then).

    Called before anything is created, so that a capture or retarget onto such a rig stops with a message
    instead of failing halfway.
    """
    animation = target.animation_data
    if animation is not None and animation.use_tweak_mode:
        raise error(f"{target.name}: its NLA is in tweak mode; leave tweak mode (Tab in the NLA editor) first")
