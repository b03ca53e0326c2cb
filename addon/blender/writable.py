"""Whether Blender lets us give an object a new action: not one linked from a library, nor one in NLA tweak mode."""

from __future__ import annotations

import bpy

from ..core.errors import HandMocapError


def refuse_unwritable(target: bpy.types.Object, error: type[HandMocapError]) -> None:
    """Raise ``error`` naming ``target`` when its animation cannot take a new action.

    A linked object (``is_editable`` false) takes an assignment but does not save it, so the action would be lost
    with the next reload; in NLA tweak mode ``animation_data.action`` is read-only. Called before anything is
    created, so that a capture or retarget onto such a rig stops with a message instead of failing halfway.
    """
    if not target.is_editable:
        library = target.library.filepath if target.library else "another file"
        raise error(f"{target.name}: it is linked from {library} and cannot be animated here; make it local first")
    animation = target.animation_data
    if animation is not None and animation.use_tweak_mode:
        raise error(f"{target.name}: its NLA is in tweak mode; leave tweak mode (Tab in the NLA editor) first")
