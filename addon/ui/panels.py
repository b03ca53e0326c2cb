"""The 3D viewport's sidebar tab "HandMocap": Capture (source, hand, smoothing, views, frames, target, keys), Rig and
Retarget."""

from __future__ import annotations

import bpy


class _HandMocapPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "HandMocap"


class VIEW3D_PT_handmocap_capture(_HandMocapPanel, bpy.types.Panel):  # noqa: N801  (Blender's class naming)
    """Footage in, a new action out."""

    bl_label = "Capture"

    def draw(self, context: bpy.types.Context) -> None:
        settings = context.scene.handmocap
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False

        layout.prop(settings, "source_type")
        if settings.source_type == "FILE":
            layout.prop(settings, "filepath")
        elif settings.source_type == "FOLDER":
            layout.prop(settings, "directory")
        else:
            layout.template_ID(settings, "clip", open="clip.open")
        layout.prop(settings, "hand", expand=True)
        layout.prop(settings, "smooth", slider=True)
        layout.prop(settings, "crop_views", expand=True)

        frames = layout.column(align=True)
        frames.prop(settings, "frame_start", text="Source Frames Start")
        frames.prop(settings, "frame_end", text="End")
        frames.prop(settings, "frame_step", text="Step")

        layout.prop(settings, "target", expand=True)
        if settings.target == "EXISTING":
            layout.prop(settings, "target_rig")
        layout.prop(settings, "frame_offset")
        layout.prop(settings, "root_motion")
        layout.prop(settings, "reduce_keys")
        tolerances = layout.column(align=True)
        tolerances.enabled = settings.reduce_keys
        tolerances.prop(settings, "rotation_tolerance", text="Tolerance Rotation")
        location = tolerances.row()
        location.enabled = settings.root_motion
        location.prop(settings, "location_tolerance", text="Location")

        row = layout.row()
        row.scale_y = 1.5
        row.operator("handmocap.capture", icon="REC")


class VIEW3D_PT_handmocap_rig(_HandMocapPanel, bpy.types.Panel):  # noqa: N801  (Blender's class naming)
    """A hand rig without animation, for posing by hand or retargeting onto."""

    bl_label = "Rig"
    bl_options = {"DEFAULT_CLOSED"}  # noqa: RUF012  (a class attribute Blender reads)

    def draw(self, context: bpy.types.Context) -> None:
        settings = context.scene.handmocap
        operator = self.layout.operator("handmocap.build_rig", icon="OUTLINER_OB_ARMATURE")
        operator.hand = "LEFT" if settings.hand == "LEFT" else "RIGHT"


class VIEW3D_PT_handmocap_retarget(_HandMocapPanel, bpy.types.Panel):  # noqa: N801  (Blender's class naming)
    """The active hand rig's capture onto another armature (Rigify, Mixamo, Unreal, VRM or a custom map)."""

    bl_label = "Retarget"
    bl_options = {"DEFAULT_CLOSED"}  # noqa: RUF012  (a class attribute Blender reads)

    def draw(self, context: bpy.types.Context) -> None:
        settings = context.scene.handmocap_retarget
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(settings, "target_rig")
        layout.prop(settings, "wrist")
        layout.prop(settings, "push_to_nla")

        layout.label(text=f"Bone map: {settings.map_name}" if len(settings.pairs) else "Bone map: detected on retarget")
        row = layout.row()
        row.template_list("HANDMOCAP_UL_bone_pairs", "", settings, "pairs", settings, "active_pair", rows=4)
        buttons = row.column(align=True)
        buttons.operator("handmocap.retarget_pair_add", icon="ADD", text="")
        buttons.operator("handmocap.retarget_pair_remove", icon="REMOVE", text="")
        files = layout.row(align=True)
        files.operator("handmocap.retarget_detect", icon="VIEWZOOM")
        files.operator("handmocap.retarget_map_load", icon="FILE_FOLDER", text="Load")
        files.operator("handmocap.retarget_map_save", icon="FILE_TICK", text="Save")

        row = layout.row()
        row.scale_y = 1.5
        row.operator("handmocap.retarget", icon="ARMATURE_DATA")
