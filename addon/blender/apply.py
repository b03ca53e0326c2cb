"""Put a capture into a scene: a new rig (or the user's) per hand, a new Action each, a matching frame range and rate.

A new rig is named as Build Rig names one (``rig.rig_name``: ``HandRig.R``, ``HandRig.L``) in a collection named
after the source. It stands at the world origin, where its armature space (the capture camera's frame) is the
world's, unless told where the captured wrist goes on the first frame with a hand (the panel's Capture puts it at
the 3D cursor, where Blender adds objects; with root motion the rig's origin, the capture camera, then stands back
from it as the camera stood from the hand). Frames without a hand are marked on the timeline (a marker
``no hand 12-17`` at the first of each bridged stretch; ``keyframes`` bridges them). With root motion the capture's
camera becomes the scene's camera; the scene's render size is left as it is.

A take of two hands (``apply_take``) gets both rigs in the one collection, each with its own Action (``take.R``,
``take.L``) and its own markers (``no left hand 65-83``: a hand that left the frame is not keyed there). With root
motion both rigs keep the same transform, so each wrist's keys put the hands where the camera saw them relative to
each other, and one camera sees both; without it each rig stands at its hand's median place in the camera, so the
hands keep their distance.

All or nothing: when any step fails, every datablock the call created is removed and what it changed (the
target's animation assignment and rotation modes, the scene's frame range, rate, camera and markers) is set back,
so the user's scene, objects, actions and keys are as before; the error goes on to the caller. What can be
checked beforehand is, before anything changes: a target whose NLA is in tweak mode (its action cannot be set, or
set back), a target without the capture's bones and a frame offset that puts the capture outside the frames a
scene can hold (``check_frame_offset``, ``check_frame_span`` for a capture yet to run).
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import bpy
import numpy as np
from mathutils import Euler, Vector

from ..core import bone_space
from ..core.capture_result import CaptureResult
from ..core.hand_model import HandModel, default_hand_model
from ..core.key_plan import KeySettings
from ..core.skeleton import SIDE_SUFFIX, blender_bone_names
from ..core.take import Take
from ..inference.placement import focal_from_fov
from ..inference.report import Report, log_report
from .keyframes import LOST_PROPERTY, KeyframeError, capture_frames, check_hand_bones, write_capture_action
from .rig import build_hand_rig, rig_name
from .writable import refuse_unwritable

log = logging.getLogger(__name__)

_DATA_KINDS: tuple[str, ...] = ("objects", "meshes", "armatures", "cameras", "actions", "collections")
"""The ``bpy.data`` collections ``apply_capture`` may add to, in the order their new members are removed."""


def capture_name(result: CaptureResult) -> str:
    """The name a capture's collection and Action take: the source file's stem, or ``HandCapture``."""
    return Path(result.source).stem or "HandCapture"


def check_frame_offset(result: CaptureResult, frame_offset: int) -> None:
    """Raise ``KeyframeError`` when ``frame_offset`` puts ``result``'s frames outside a scene's possible range."""
    frames = capture_frames(result, frame_offset)
    check_frame_span(frame_offset, int(frames[-1] - frames[0]))


def check_frame_span(frame_offset: int, span: int) -> None:
    """Raise ``KeyframeError`` when keys on frames ``frame_offset`` … ``frame_offset + span`` leave a scene's range.

    A scene's range lies within frames 0 … 1 048 574 (the hard limits of ``Scene.frame_start``/``frame_end``), and
    Blender clamps a value beyond them without a word: a negative offset would leave the keys where they are but
    shorten the scene's range, and with it the frames a ``.bvh`` or ``.fbx`` bakes.
    """
    limits = bpy.types.Scene.bl_rna.properties
    lowest, highest = limits["frame_start"].hard_min, limits["frame_end"].hard_max
    if frame_offset < lowest:
        raise KeyframeError(f"frame offset {frame_offset}: Blender's scene range cannot start before frame {lowest}")
    if frame_offset + span > highest:
        end = frame_offset + span
        raise KeyframeError(
            f"frame offset {frame_offset}: the capture would end on frame {end}, after Blender's last ({highest})"
        )


def apply_capture(
    scene: bpy.types.Scene,
    result: CaptureResult,
    target: bpy.types.Object | None = None,
    hand_model: HandModel | None = None,
    frame_offset: int = 1,
    root_motion: bool = False,
    action_name: str | None = None,
    focal: float | None = None,
    keys: KeySettings | None = None,
    report: Report = log_report,
    wrist_at: tuple[float, float, float] | None = None,
) -> bpy.types.Object:
    """Animate a hand rig with ``result`` in ``scene`` (module docstring).

    Args:
        scene: the scene to add to; its view layer must be the context's (edit mode builds the bones).
        result: the capture.
        target: a rig with the capture's 16 bones (one ``build_hand_rig`` made); ``None`` builds one at the
            capture's β into a new collection named after the source.
        hand_model: the model the new rig is built from (the bundled one by default).
        frame_offset: the Blender frame of the capture's first entry, 0 or later (``check_frame_offset``).
        root_motion: key the wrist position from ``root_cam`` and add a camera, parented to the rig, that sees
            the rig as the capture's camera did, across the footage's longer side; it becomes the scene's camera.
        action_name: the new Action's name (the source's stem by default).
        focal: the capture camera's focal length in pixels for that camera (default: the capture's own
            ``focal``, else the pipeline's 60° view).
        keys: which samples become keys (``keyframes.write_capture_action``).
        report: gets the writer's line on the keys.
        wrist_at: where a new rig's wrist is on the first frame with the hand, world space (``None``: the rig at
            the origin).

    Returns:
        The animated rig.

    Raises:
        KeyframeError: before any change, for a target in NLA tweak mode or without the capture's bones, or a frame
            offset out of range.
    """
    targets = {} if target is None else {result.hand: target}
    take = Take((result,))
    rigs = apply_take(
        scene, take, targets, hand_model, frame_offset, root_motion, action_name, focal, keys, report, wrist_at
    )
    return rigs[0]


def apply_take(
    scene: bpy.types.Scene,
    take: Take,
    targets: Mapping[str, bpy.types.Object] | None = None,
    hand_model: HandModel | None = None,
    frame_offset: int = 1,
    root_motion: bool = False,
    action_name: str | None = None,
    focal: float | None = None,
    keys: KeySettings | None = None,
    report: Report = log_report,
    wrist_at: tuple[float, float, float] | None = None,
) -> tuple[bpy.types.Object, ...]:
    """Animate a rig per hand of ``take`` in ``scene``, each with its own new Action (module docstring).

    Args:
        take: the capture's hands (one or two).
        targets: ``{side: rig}``, the rigs to key for some sides (with that side's 16 bones); the other sides get
            new rigs, built at their β into one new collection named after the source.
        action_name: the new Action's name (the source's stem by default); with two hands each Action adds its
            side, ``take.R`` and ``take.L``.
        root_motion: key each wrist's position from its ``root_cam``; the rigs keep one transform, so the hands
            stand where the camera saw them relative to each other, and one camera (``apply_capture``'s) sees both.
        wrist_at: where a new rig's wrist is on its first frame with a hand, world space; two new rigs move
            together, the midpoint of their wrists there. ``None``: the rigs at the origin.
        hand_model, frame_offset, focal, keys, report: as for ``apply_capture``.

    Without root motion the rigs of two hands stand apart, each at its wrist's median camera-space position over
    the frames with it, measured from the midpoint of the two (a rig of one hand stays at the origin).

    Returns:
        The animated rigs, in the take's order (right first).

    Raises:
        KeyframeError: before any change, for a target in NLA tweak mode or without its side's bones, or a frame
            offset out of range.
    """
    targets = dict(targets or {})
    unknown = [side for side in targets if side not in take.sides]
    if unknown:
        raise KeyframeError(f"{take.source or 'capture'} holds no {unknown[0]} hand for {targets[unknown[0]].name}")
    for side, target in targets.items():
        refuse_unwritable(target, KeyframeError)
        check_hand_bones(target, (side,))
    check_frame_offset(take.hands[0], frame_offset)
    name = capture_name(take.hands[0])
    undo = _Undo.record(scene, list(targets.values()))
    try:
        collection = None
        rigs = []
        for result in take:
            rig = targets.get(result.hand)
            if rig is None:
                if collection is None:
                    collection = bpy.data.collections.new(name)
                    scene.collection.children.link(collection)
                model = hand_model or default_hand_model()
                rig = build_hand_rig(collection, model, result.beta, result.hand, name=rig_name(result.hand))
            rigs.append(rig)
        new_rigs = [rig for result, rig in zip(take, rigs, strict=True) if result.hand not in targets]
        _place(take, rigs, new_rigs, root_motion, wrist_at)
        for result, rig in zip(take, rigs, strict=True):
            named = action_name or name
            if len(take) > 1:
                named = f"{named}.{SIDE_SUFFIX[result.hand]}"
            action = write_capture_action(rig, result, named, frame_offset, root_motion, keys, report)
            _mark_lost_frames(scene, action, f"no {result.hand} hand" if len(take) > 1 else "no hand")
        if root_motion:
            _add_camera(scene, rigs[0], take.hands[0], focal if focal is not None else take.focal)
        frames = capture_frames(take.hands[0], frame_offset)
        scene.frame_start, scene.frame_end = int(frames[0]), math.ceil(frames[-1])  # a variable rate's last key
        scene.render.fps = max(1, round(take.fps))
        scene.render.fps_base = scene.render.fps / take.fps
    except BaseException:
        undo.restore()
        raise
    names = ", ".join(rig.name for rig in rigs)
    log.info("%s: %d frames on %s (%s)", name, take.num_frames, names, take.label)
    return tuple(rigs)


def _place(
    take: Take,
    rigs: list[bpy.types.Object],
    new_rigs: list[bpy.types.Object],
    root_motion: bool,
    wrist_at: tuple[float, float, float] | None,
) -> None:
    """Move the new rigs (turned, unscaled; ``apply_take``): with root motion, the midpoint of the wrists on their
    first frames with a hand to ``wrist_at``; without, the rest wrist of one hand, or the midpoint of two hands each
    standing at its median wrist, to ``wrist_at``. ``wrist_at`` ``None``: that point stays where the capture camera
    (with root motion) or the origin puts it."""
    placed = take.hands[0].root_cam is not None
    anchor = np.zeros(3)
    if root_motion and placed:
        anchor = np.mean([_first_wrist(result) for result in take], axis=0)
    for result, rig in zip(take, rigs, strict=True):
        if rig not in new_rigs:
            continue
        turn = Euler(rig.rotation_euler).to_matrix()
        offset = np.zeros(3)
        if placed and len(take) > 1 and not root_motion:
            offset = _median_wrist(result) - np.mean([_median_wrist(hand) for hand in take], axis=0)
        if wrist_at is None:
            rig.location = turn @ Vector(bone_space.to_armature(offset).tolist())
        else:
            rig.location = Vector(wrist_at) + turn @ Vector(bone_space.to_armature(offset - anchor).tolist())


def _first_wrist(result: CaptureResult) -> np.ndarray:
    """``(3,)`` camera metres: the wrist on the first frame with the hand (the first frame if none has it)."""
    return result.root_cam[int(np.argmax(result.presence))]


def _median_wrist(result: CaptureResult) -> np.ndarray:
    """``(3,)`` camera metres: the median wrist over the frames with the hand (all frames if none has it)."""
    presence = result.presence
    return np.median(result.root_cam[presence if presence.any() else slice(None)], axis=0)


def _mark_lost_frames(scene: bpy.types.Scene, action: bpy.types.Action, label: str) -> None:
    """A timeline marker ``LABEL FIRST-LAST`` (``no hand 16-17``) at the start of each stretch the writer bridged."""
    bounds = list(action.get(LOST_PROPERTY, []))
    for first, last in zip(bounds[0::2], bounds[1::2], strict=True):
        scene.timeline_markers.new(f"{label} " + (f"{first}" if first == last else f"{first}-{last}"), frame=first)


def _add_camera(scene: bpy.types.Scene, rig: bpy.types.Object, result: CaptureResult, focal: float | None) -> None:
    """The capture's camera, made the scene's: at the rig's origin with the rig's axes, since armature space is that
    camera's frame in a Blender camera's own axes (looking down −Z, +Y up). Its angle spans the footage's longer
    side, as ``focal_from_fov``'s does; a render of another shape shows that side whole."""
    camera = bpy.data.cameras.new(f"{rig.name}_camera")
    width, height = result.image_size
    camera.sensor_fit = "HORIZONTAL" if width >= height else "VERTICAL"
    camera.angle = 2.0 * math.atan(0.5 * max(result.image_size) / (focal or focal_from_fov(result.image_size)))
    camera.clip_start = 0.01
    camera_object = bpy.data.objects.new(camera.name, camera)
    for collection in rig.users_collection:
        collection.objects.link(camera_object)
    camera_object.parent = rig
    scene.camera = camera_object


@dataclass
class _Undo:
    """What ``apply_take`` may change, recorded before it starts, and how to set it back."""

    targets: list[bpy.types.Object]
    scene: bpy.types.Scene
    existing: dict[str, set[int]]
    markers: set[int]
    settings: list[tuple[bpy.types.bpy_struct, str, object]]
    animations: list[tuple[bpy.types.Action | None, bpy.types.ActionSlot | None] | None] = field(default_factory=list)
    fake_users: dict[int, bool] = field(default_factory=dict)

    @classmethod
    def record(cls, scene: bpy.types.Scene, targets: list[bpy.types.Object]) -> _Undo:
        render = scene.render
        fields = [(scene, "frame_start"), (scene, "frame_end"), (scene, "camera")]
        fields += [(render, name) for name in ("fps", "fps_base")]
        undo = cls(
            targets=targets,
            scene=scene,
            existing={kind: {item.session_uid for item in getattr(bpy.data, kind)} for kind in _DATA_KINDS},
            markers={marker.as_pointer() for marker in scene.timeline_markers},
            settings=[(owner, name, getattr(owner, name)) for owner, name in fields],
            fake_users={action.session_uid: action.use_fake_user for action in bpy.data.actions},
        )
        names = {bone for hand in ("right", "left") for bone in blender_bone_names(hand)}
        for target in targets:
            animation = target.animation_data
            undo.animations.append(None if animation is None else (animation.action, animation.action_slot))
            if target.pose is not None:
                bones = [bone for bone in target.pose.bones if bone.name in names]
                undo.settings += [(bone, "rotation_mode", bone.rotation_mode) for bone in bones]
        return undo

    def restore(self) -> None:
        """Set back what ``record`` saw and remove every datablock created since, one step at a time.

        Every step is tried even when one before it fails, so that a target whose action cannot be set back
        still loses the new datablocks and the scene still gets its range back. Each failure is logged with its
        traceback and the first is raised once all were tried (with the error that started the rollback as its
        context), rather than only logged: a rollback that fell short leaves part of the capture in the scene, and a
        caller given only the original error would report the scene as unchanged, so the user might save over their
        work what the rollback left behind.
        """
        failures: list[Exception] = []
        for label, step in self._steps():
            try:
                step()
            except Exception as error:
                log.exception("rollback: could not %s", label)
                failures.append(error)
        if failures:
            raise failures[0]

    def _steps(self) -> Iterator[tuple[str, Callable[[], None]]]:
        """``(what it does, the step)`` in the order ``restore`` takes them: the new datablocks go last."""
        for target, animation in zip(self.targets, self.animations, strict=True):
            yield f"set back the action of {target.name}", functools.partial(_restore_animation, target, animation)
        for action in bpy.data.actions:
            if action.session_uid in self.fake_users:
                fake_user = self.fake_users[action.session_uid]
                yield (
                    f"set back {action!r}.use_fake_user",
                    functools.partial(setattr, action, "use_fake_user", fake_user),
                )
        for owner, name, value in self.settings:
            yield f"set back {owner!r}.{name}", functools.partial(setattr, owner, name, value)
        yield "remove the new markers", self._remove_markers
        yield "remove the new datablocks", self._remove_created

    def _remove_markers(self) -> None:
        markers = self.scene.timeline_markers
        for marker in [marker for marker in markers if marker.as_pointer() not in self.markers]:
            markers.remove(marker)

    def _remove_created(self) -> None:
        created = [
            item
            for kind in _DATA_KINDS
            for item in getattr(bpy.data, kind)
            if item.session_uid not in self.existing[kind]
        ]
        bpy.data.batch_remove(created)
        log.debug("rolled back %d new datablocks", len(created))


def _restore_animation(
    target: bpy.types.Object, animation: tuple[bpy.types.Action | None, bpy.types.ActionSlot | None] | None
) -> None:
    """Give ``target`` back the action and slot it had (``None``: no animation data)."""
    if animation is None:
        target.animation_data_clear()
    else:
        action, slot = animation
        target.animation_data.action = action
        if action is not None:
            target.animation_data.action_slot = slot
