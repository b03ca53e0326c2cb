"""Retargeting in the UI: the custom bone map as a list of (our bone, target bone) pairs, and its operators.

``HANDMOCAP_PG_retarget`` holds the target rig, the pairs and the options; ``retarget_settings`` is the one place
that says where it lives (``Scene.handmocap_retarget``, added by ``register``). The operators are thin: Detect fills
the pairs from the preset that fits the target (``blender.retarget.detect_bone_map``), Save and Load write and read
the pairs as a JSON bone map, Retarget bakes the active hand rig's action onto the target in the chosen wrist mode
(``blender.retarget.retarget_hands``; with a selected hand rig of the other side, as a two-hand capture leaves them,
both hands in one Action, Detect then mapping both sides), its report lines (the bones keyed, a Rigify switch hiding
them) shown as the operator's. A ``HandMocapError`` becomes ``self.report({'ERROR'}, ...)`` and ``{'CANCELLED'}``.
Panels draw ``HANDMOCAP_UL_bone_pairs`` over ``pairs`` with ``active_pair`` as its index.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import bpy

from ..blender import retarget
from ..core.errors import HandMocapError
from ..core.retarget import SIDES, BoneMap, checked_bone_map

log = logging.getLogger(__name__)


def _is_armature(_settings: HANDMOCAP_PG_retarget, obj: bpy.types.Object) -> bool:
    return obj.type == "ARMATURE"


class HANDMOCAP_PG_bone_pair(bpy.types.PropertyGroup):  # noqa: N801  (Blender's class naming)
    """One entry of a bone map."""

    source: bpy.props.StringProperty(name="Ours", description="Our bone (hand.R, index.01.R … little.03.L)")
    target: bpy.props.StringProperty(name="Target", description="The target rig's bone that follows it")


class HANDMOCAP_PG_retarget(bpy.types.PropertyGroup):  # noqa: N801
    """Where a capture is retargeted to, through which bone map, and how."""

    target_rig: bpy.props.PointerProperty(
        name="Target", description="The armature that gets the new action", type=bpy.types.Object, poll=_is_armature
    )
    pairs: bpy.props.CollectionProperty(type=HANDMOCAP_PG_bone_pair)
    active_pair: bpy.props.IntProperty(name="Active Pair", default=0, min=0)
    map_name: bpy.props.StringProperty(name="Map Name", description="The bone map's name", default="custom")
    wrist: bpy.props.EnumProperty(
        name="Wrist",
        description="What the target's hand bone does",
        items=(
            ("FINGERS", "Fingers Only", "Key the fingers only; the target's hand stays as its arm holds it"),
            ("RELATIVE", "Wrist Relative", "Turn the target's hand as the captured hand turns after its first frame"),
            ("CAMERA", "Camera Space", "Copy the captured hand's orientation as the camera saw it (a floating hand)"),
        ),
        default="FINGERS",
    )
    push_to_nla: bpy.props.BoolProperty(
        name="Push to NLA",
        description="Put the new action in a new NLA track, leaving the active action",
        default=False,
    )

    def bone_map(self) -> BoneMap:
        """The pairs as a checked ``BoneMap`` (unknown bones of ours and repeated targets are errors)."""
        return checked_bone_map(self.map_name or "custom", {pair.source: pair.target for pair in self.pairs})

    def set_bone_map(self, bone_map: BoneMap, hand: str | None = None) -> str:
        """Show ``bone_map`` in the list (only ``hand``'s pairs when given); returns a one-line summary for the
        operator's report, counting the bones of one hand (both sides' when the map holds both and no hand is given).
        """
        pairs = bone_map.for_hand(hand) if hand else bone_map.bones
        self.pairs.clear()
        for ours, theirs in pairs.items():
            pair = self.pairs.add()
            pair.source, pair.target = ours, theirs
        self.map_name = bone_map.name
        self.active_pair = 0
        sides = [side for side in SIDES if bone_map.for_hand(side)] if not hand else [hand]
        counts = " and ".join(f"{len(bone_map.for_hand(side))} of 16 {side}-hand bones" for side in sides)
        return f"{bone_map.label}: {counts or 'no bones'} mapped"


def retarget_settings(context: bpy.types.Context) -> HANDMOCAP_PG_retarget:
    return context.scene.handmocap_retarget


class HANDMOCAP_UL_bone_pairs(bpy.types.UIList):  # noqa: N801
    """Our bone on the left, the target's bone (searched among the target rig's bones) on the right."""

    def draw_item(
        self,
        context: bpy.types.Context,
        layout: bpy.types.UILayout,
        _data: bpy.types.AnyType,
        item: HANDMOCAP_PG_bone_pair,
        _icon: int,
        _active_data: bpy.types.AnyType,
        _active_property: str,
        _index: int = 0,
        _flt_flag: int = 0,
    ) -> None:
        row = layout.row(align=True)
        row.prop(item, "source", text="", emboss=False)
        target = retarget_settings(context).target_rig
        if target is not None:
            row.prop_search(item, "target", target.data, "bones", text="")
        else:
            row.prop(item, "target", text="")


def _run(operator: bpy.types.Operator, work: Callable[[], str]) -> set[str]:
    """Call ``work()``; a ``HandMocapError`` becomes an error report and ``{'CANCELLED'}``."""
    try:
        message = work()
    except HandMocapError as error:
        operator.report({"ERROR"}, str(error))
        return {"CANCELLED"}
    operator.report({"INFO"}, message)
    return {"FINISHED"}


def captured_rigs(context: bpy.types.Context) -> list[bpy.types.Object]:
    """The hand rigs to retarget: the active object, when it is one of our hand rigs, and the selected hand rig of the
    other side (a two-hand capture's pair), if exactly one is selected; ``[]`` when the active object is none."""
    active = context.active_object
    side = _captured_hand(active)
    if side is None:
        return []
    others = [obj for obj in context.selected_objects if obj != active and _captured_hand(obj) not in (None, side)]
    return [active, *others] if len(others) == 1 else [active]


def _captured_hand(obj: bpy.types.Object | None) -> str | None:
    """``"right"`` or ``"left"`` when ``obj`` is one of our hand rigs, else ``None``."""
    if obj is None or obj.type != "ARMATURE":
        return None
    try:
        return retarget.source_hand(obj)
    except HandMocapError:
        return None


class HANDMOCAP_OT_retarget_detect(bpy.types.Operator):  # noqa: N801
    """Fill the bone map from the preset (Rigify, Mixamo, Unreal, VRM) that fits the target's bone names"""

    bl_idname = "handmocap.retarget_detect"
    bl_label = "Detect Bone Map"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012  (a class attribute Blender reads)

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if retarget_settings(context).target_rig is None:
            cls.poll_message_set("Choose the target armature first")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        settings = retarget_settings(context)

        # The capture's side, when the active object is one of our rigs: its bones are the ones to map (both sides'
        # for a selected pair of them).
        rigs = captured_rigs(context)
        hand = _captured_hand(rigs[0]) if len(rigs) == 1 else None

        def detect() -> str:
            return settings.set_bone_map(retarget.detect_bone_map(settings.target_rig, hand), hand)

        return _run(self, detect)


class HANDMOCAP_OT_retarget_pair_add(bpy.types.Operator):  # noqa: N801
    """Add a pair to the bone map"""

    bl_idname = "handmocap.retarget_pair_add"
    bl_label = "Add Pair"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    def execute(self, context: bpy.types.Context) -> set[str]:
        settings = retarget_settings(context)
        settings.pairs.add()
        settings.active_pair = len(settings.pairs) - 1
        return {"FINISHED"}


class HANDMOCAP_OT_retarget_pair_remove(bpy.types.Operator):  # noqa: N801
    """Remove the selected pair from the bone map"""

    bl_idname = "handmocap.retarget_pair_remove"
    bl_label = "Remove Pair"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        settings = retarget_settings(context)
        if not 0 <= settings.active_pair < len(settings.pairs):
            cls.poll_message_set("Select a pair first")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        settings = retarget_settings(context)
        settings.pairs.remove(settings.active_pair)
        settings.active_pair = max(0, min(settings.active_pair, len(settings.pairs) - 1))
        return {"FINISHED"}


class _BoneMapFile:
    """A JSON file picked in the file browser, starting in the extension's bone-map folder when there is one."""

    filepath: bpy.props.StringProperty(subtype="FILE_PATH", options={"SKIP_SAVE"})
    filter_glob: bpy.props.StringProperty(default="*.json", options={"HIDDEN"})

    def invoke(self, context: bpy.types.Context, _event: bpy.types.Event) -> set[str]:
        try:
            folder = retarget.bone_map_folder()
        except HandMocapError:
            folder = Path(bpy.path.abspath("//") or Path.home())
        self.filepath = str(folder / f"{retarget_settings(context).map_name or 'custom'}.json")
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}


class HANDMOCAP_OT_retarget_map_save(_BoneMapFile, bpy.types.Operator):  # noqa: N801
    """Save the bone map as a JSON file"""

    bl_idname = "handmocap.retarget_map_save"
    bl_label = "Save Bone Map"

    def execute(self, context: bpy.types.Context) -> set[str]:
        settings = retarget_settings(context)
        return _run(self, lambda: f"saved {retarget.save_bone_map(settings.bone_map(), self.filepath)}")


class HANDMOCAP_OT_retarget_map_load(_BoneMapFile, bpy.types.Operator):  # noqa: N801
    """Load a bone map from a JSON file"""

    bl_idname = "handmocap.retarget_map_load"
    bl_label = "Load Bone Map"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    def execute(self, context: bpy.types.Context) -> set[str]:
        settings = retarget_settings(context)

        def load() -> str:
            return settings.set_bone_map(retarget.load_bone_map(self.filepath))

        return _run(self, load)


class HANDMOCAP_OT_retarget(bpy.types.Operator):  # noqa: N801
    """Bake the active hand rig's capture (with the selected rig of its other hand) onto the target as a new action"""

    bl_idname = "handmocap.retarget"
    bl_label = "Retarget"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        settings = retarget_settings(context)
        source = context.active_object
        problem = ""
        if context.mode != "OBJECT":
            problem = "Switch to Object Mode first"
        elif source is None or source.type != "ARMATURE":
            problem = "Make the captured hand rig the active object"
        elif settings.target_rig is None or settings.target_rig == source:
            problem = "Choose a target armature other than the hand rig"
        if problem:
            cls.poll_message_set(problem)
        return not problem

    def execute(self, context: bpy.types.Context) -> set[str]:
        settings = retarget_settings(context)

        def bake() -> str:
            bone_map = settings.bone_map() if len(settings.pairs) else None
            action = retarget.retarget_hands(
                captured_rigs(context) or [context.active_object],
                settings.target_rig,
                bone_map,
                wrist=settings.wrist.lower(),
                push_to_nla=settings.push_to_nla,
                report=lambda level, message: self.report({level}, message),
            )
            return f"{settings.target_rig.name}: new action {action.name}"

        return _run(self, bake)


classes = (
    HANDMOCAP_PG_bone_pair,
    HANDMOCAP_PG_retarget,
    HANDMOCAP_UL_bone_pairs,
    HANDMOCAP_OT_retarget_detect,
    HANDMOCAP_OT_retarget_pair_add,
    HANDMOCAP_OT_retarget_pair_remove,
    HANDMOCAP_OT_retarget_map_save,
    HANDMOCAP_OT_retarget_map_load,
    HANDMOCAP_OT_retarget,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register() -> None:
    """Register the classes, then add ``Scene.handmocap_retarget``."""
    _register_classes()
    bpy.types.Scene.handmocap_retarget = bpy.props.PointerProperty(type=HANDMOCAP_PG_retarget)


def unregister() -> None:
    """Remove ``Scene.handmocap_retarget``, then unregister the classes in reverse order."""
    del bpy.types.Scene.handmocap_retarget
    _unregister_classes()
