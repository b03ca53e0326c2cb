"""A scene's capture settings: one PropertyGroup at ``Scene.handmocap``, saved with the .blend.

The panel edits it; ``HANDMOCAP_OT_capture`` turns it into a frozen ``CaptureSettings`` when it starts, so the
worker never reads Blender data.
"""

from __future__ import annotations

import math
from pathlib import Path

import bpy

from ..core.errors import HandMocapError
from ..core.filters import DEFAULT_SMOOTH
from ..core.key_plan import DEFAULT_LOCATION_TOLERANCE, DEFAULT_ROTATION_TOLERANCE, KeySettings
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
    ("BOTH", "Both", "Both hands, each kept apart through crossings: a new rig per hand (HandRig.R, HandRig.L)"),
)
PATH_OPTIONS = {"PATH_SUPPORTS_BLEND_RELATIVE"} if bpy.app.version >= (4, 5, 0) else set()
"""Paths may be ``//``-relative to the .blend (``source_path`` resolves them); Blender 4.5 added the flag saying so."""
CROP_VIEW_ITEMS = (
    ("5", "5", "DetNet reads the crop and four turned, zoomed copies of it, combined by the median: 5 times the time"),
    ("3", "3", "The crop and two turned, zoomed copies: about two thirds of the time of 5"),
    ("1", "1", "The crop alone: fastest (the default; on the bundled sample also the closest)"),
)
TARGET_ITEMS = (
    ("NEW", "New Rig", "Build a new hand rig at the captured shape and animate it"),
    ("EXISTING", "Existing Rig", "Add the capture as a new action on an existing hand armature"),
)


class SourcePathError(HandMocapError, ValueError):
    """The chosen source path cannot be resolved (a ``//`` path in a file that is not saved)."""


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
        description="Strength of the smoothing of joints, rotations and the wrist path (0: off)",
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
    reduce_keys: bpy.props.BoolProperty(
        name="Reduce Keys",
        description="Smooth Bézier keys, only those needed to stay within the tolerances (else a key on every frame)",
        default=True,
    )
    rotation_tolerance: bpy.props.FloatProperty(
        name="Rotation Tolerance",
        description="Largest turn of a bone away from the capture on any frame",
        subtype="ANGLE",
        default=DEFAULT_ROTATION_TOLERANCE,
        min=math.radians(0.01),
        soft_max=math.radians(5.0),
    )
    location_tolerance: bpy.props.FloatProperty(
        name="Location Tolerance",
        description="Largest offset of the wrist from the capture on any frame (root motion)",
        subtype="DISTANCE",
        unit="LENGTH",
        default=DEFAULT_LOCATION_TOLERANCE,
        min=1e-5,
        soft_max=0.01,
        precision=4,
    )

    def source_problem(self) -> str:
        """Why no usable source is chosen yet ("" once one is), for the Capture button's poll message."""
        if self.source_type == "FILE" and not self.filepath:
            return "Choose a video file to capture"
        if self.source_type == "FOLDER" and not self.directory:
            return "Choose an image folder to capture"
        if self.source_type == "CLIP" and self.clip is None:
            return "Choose a Movie Clip to capture"
        return _unsaved_relative(self._raw_path())

    def source_path(self) -> Path:
        """The chosen video, image file or image folder as an absolute path (Blender's ``//`` resolved).

        A Movie Clip of an image sequence names one of its images; the capture reads that image's folder.

        Raises:
            SourcePathError: for a ``//`` path while the .blend it would be relative to is not saved yet.
        """
        problem = _unsaved_relative(self._raw_path())
        if problem:
            raise SourcePathError(problem)
        if self.source_type == "FILE":
            return Path(bpy.path.abspath(self.filepath))
        if self.source_type == "FOLDER":
            return Path(bpy.path.abspath(self.directory))
        path = Path(bpy.path.abspath(self.clip.filepath, library=self.clip.library))
        return path.parent if self.clip.source == "SEQUENCE" else path

    def _raw_path(self) -> str:
        """The path as the user gave it (a Movie Clip's relative to its library, if linked, so never our concern)."""
        if self.source_type == "FILE":
            return self.filepath
        if self.source_type == "FOLDER":
            return self.directory
        return "" if self.clip is None or self.clip.library is not None else self.clip.filepath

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

    def key_settings(self) -> KeySettings:
        """How the capture's keys are written (``core.key_plan``)."""
        return KeySettings(
            reduce=self.reduce_keys,
            rotation_tolerance=self.rotation_tolerance,
            location_tolerance=self.location_tolerance,
        )


def _unsaved_relative(path: str) -> str:
    """Why ``path`` cannot be found: a ``//`` path (relative to the .blend) while the .blend is not saved; else ""."""
    if path.startswith("//") and not bpy.data.filepath:
        return f"{path} is relative to the .blend file, which is not saved yet: save it, or choose the file again"
    return ""
