"""A scene's capture settings: one PropertyGroup at ``Scene.handmocap``, saved with the .blend.

The panel edits it; ``HANDMOCAP_OT_capture`` turns it into a frozen ``CaptureSettings`` when it starts, so the
worker never reads Blender data.
"""

from __future__ import annotations

from pathlib import Path

import bpy

from ..core.filters import DEFAULT_SMOOTH
from ..inference.crop_views import DEFAULT_CROP_VIEWS
from ..inference.frame_source import FrameRange

SOURCE_ITEMS = (
    ("FILE", "Video", "A video file (or a single image)"),
    ("FOLDER", "Image Folder", "A folder of numbered images, read in natural order at the scene's frame rate"),
    ("CLIP", "Movie Clip", "A Movie Clip of this file: its video, or the folder of its image sequence"),
)
HAND_ITEMS = (
    ("RIGHT", "Right", "The footage shows a right hand"),
    ("LEFT", "Left", "The footage shows a left hand (mirrored for the models and back)"),
    ("AUTO", "Auto", "Decide once per sequence from the models' confidence in both views"),
)
PATH_OPTIONS = {"PATH_SUPPORTS_BLEND_RELATIVE"} if bpy.app.version >= (4, 5, 0) else set()
"""Paths may be ``//``-relative to the .blend (``source_path`` resolves them); Blender 4.5 added the flag saying so."""
CROP_VIEW_ITEMS = (
    ("5", "5", "DetNet reads the crop and four turned, zoomed copies of it, combined by the median: most accurate"),
    ("3", "3", "The crop and two turned, zoomed copies: about two thirds of the time of 5"),
    ("1", "1", "The crop alone: fastest, least accurate"),
)
TARGET_ITEMS = (
    ("NEW", "New Rig", "Build a new hand rig at the captured shape and animate it"),
    ("EXISTING", "Existing Rig", "Add the capture as a new action on an existing hand armature"),
)


def _is_armature(_settings: HANDMOCAP_PG_settings, obj: bpy.types.Object) -> bool:
    return obj.type == "ARMATURE"


class HANDMOCAP_PG_settings(bpy.types.PropertyGroup):  # noqa: N801  (Blender's class naming)
    """What to capture and where the animation goes."""

    source_type: bpy.props.EnumProperty(name="Source", items=SOURCE_ITEMS, default="FILE")
    filepath: bpy.props.StringProperty(
        name="Video", description="The video to capture", subtype="FILE_PATH", options=PATH_OPTIONS
    )
    directory: bpy.props.StringProperty(
        name="Folder", description="The image folder to capture", subtype="DIR_PATH", options=PATH_OPTIONS
    )
    clip: bpy.props.PointerProperty(name="Clip", description="The Movie Clip to capture", type=bpy.types.MovieClip)
    hand: bpy.props.EnumProperty(name="Hand", items=HAND_ITEMS, default="RIGHT")
    frame_start: bpy.props.IntProperty(
        name="Start", description="First source frame to capture (0-based)", default=0, min=0
    )
    frame_end: bpy.props.IntProperty(
        name="End", description="Stop before this source frame (0: capture to the last frame)", default=0, min=0
    )
    frame_step: bpy.props.IntProperty(name="Step", description="Capture every Step-th frame", default=1, min=1)
    smooth: bpy.props.FloatProperty(
        name="Smoothing",
        description="Strength of the One Euro filters on joints, rotations and the wrist path (0: off)",
        default=DEFAULT_SMOOTH,
        min=0.0,
        max=1.0,
        subtype="FACTOR",
    )
    crop_views: bpy.props.EnumProperty(name="Views", items=CROP_VIEW_ITEMS, default=str(DEFAULT_CROP_VIEWS))
    target: bpy.props.EnumProperty(name="Target", items=TARGET_ITEMS, default="NEW")
    target_rig: bpy.props.PointerProperty(
        name="Rig", description="The armature that gets the new action", type=bpy.types.Object, poll=_is_armature
    )
    root_motion: bpy.props.BoolProperty(
        name="Root Motion", description="Move the rig along the wrist's path in the camera (else it stays put)"
    )
    frame_offset: bpy.props.IntProperty(
        name="Frame Offset",
        description="Scene frame of the first captured frame (0 or later: a scene cannot start before frame 0)",
        default=1,
        min=0,
    )

    def source_problem(self) -> str:
        """Why no source is chosen yet ("" once one is), for the Capture button's poll message."""
        if self.source_type == "FILE" and not self.filepath:
            return "Choose a video file to capture"
        if self.source_type == "FOLDER" and not self.directory:
            return "Choose an image folder to capture"
        if self.source_type == "CLIP" and self.clip is None:
            return "Choose a Movie Clip to capture"
        return ""

    def source_path(self) -> Path:
        """The chosen video, image file or image folder as an absolute path (Blender's ``//`` resolved).

        A Movie Clip of an image sequence names one of its images; the capture reads that image's folder.
        """
        if self.source_type == "FILE":
            return Path(bpy.path.abspath(self.filepath))
        if self.source_type == "FOLDER":
            return Path(bpy.path.abspath(self.directory))
        path = Path(bpy.path.abspath(self.clip.filepath, library=self.clip.library))
        return path.parent if self.clip.source == "SEQUENCE" else path

    def source_fps(self, scene: bpy.types.Scene) -> float | None:
        """Frame rate to impose on the source: the scene's for an image folder, the clip's for a clip's image
        sequence, ``None`` (the file's own) for videos."""
        if self.source_type == "FOLDER":
            return scene.render.fps / scene.render.fps_base
        if self.source_type == "CLIP" and self.clip.source == "SEQUENCE":
            return float(self.clip.fps)
        return None

    def frame_range(self) -> FrameRange:
        """The source frames to capture; raises ``FrameSourceError`` for an empty range."""
        return FrameRange(self.frame_start, self.frame_end or None, self.frame_step)

    def target_object(self) -> bpy.types.Object | None:
        """The armature to animate, or ``None`` for a new rig."""
        return self.target_rig if self.target == "EXISTING" else None
