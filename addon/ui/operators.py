"""The operators: Capture (footage → a new action on a new or existing rig; both hands: a new rig each) and Build Rig.

Both are thin: Capture hands a frozen ``CaptureSettings`` to a ``worker.CaptureJob`` and, back on the main thread,
gives the job's take to ``blender.apply.apply_take``; Build Rig calls ``blender.rig.build_hand_rig``. Errors a
user can act on become ``self.report({'ERROR'}, ...)`` and ``{'CANCELLED'}``. A capture that is cancelled or
fails leaves the scene as it was: nothing touches Blender data before the capture succeeded, and
``apply_take`` removes what it created when it fails. What would make ``apply_take`` refuse whatever the
capture gives (an existing rig that is not in the scene, is linked from a library, or has its NLA in tweak mode)
is refused before the capture starts, as are a target without the hand's bones, a frame offset that would put the
keys past Blender's last frame, and a ``//`` source path in a file never saved; the target, frame offset, root
motion and key settings are those chosen then, and the target is looked at again when the capture ends. Without a
window (``blender -b``) the capture writes its progress to stderr, since Blender shows an operator's reports only
once it ends. Captures still running when the add-on is disabled are stopped (``stop_running_captures``).
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ..blender.apply import apply_take, check_frame_span
from ..blender.keyframes import KeyframeError, check_hand_bones
from ..blender.rig import build_hand_rig, rig_name
from ..blender.writable import refuse_unwritable
from ..core.hand_model import HandModel, default_hand_model
from ..core.key_plan import KeySettings
from ..inference.frame_source import open_frame_source
from ..inference.pipeline import CaptureSettings
from ..inference.report import CaptureCancelledError
from . import preferences
from .worker import USER_ERRORS, CaptureJob, ProgressLines

log = logging.getLogger(__name__)

TIMER_SECONDS = 0.1
"""How often the modal capture looks at its worker thread."""

NAVIGATION_EVENTS = frozenset(
    {"MIDDLEMOUSE", "WHEELUPMOUSE", "WHEELDOWNMOUSE", "TRACKPADPAN", "TRACKPADZOOM", "MOUSEMOVE", "INBETWEEN_MOUSEMOVE"}
)
"""Events a running capture lets through, so the view can be moved; every other one (but Esc) is held back,
so that the scene cannot change under the capture."""


@dataclass(frozen=True)
class _Destination:
    """Where a capture's animation goes, as chosen when it started."""

    scene: bpy.types.Scene
    target: bpy.types.Object | None
    frame_offset: int
    root_motion: bool
    keys: KeySettings

    @classmethod
    def chosen(cls, scene: bpy.types.Scene) -> _Destination:
        """The scene's choice, refused (``KeyframeError``) where its rig cannot take the animation: not in the scene,
        not writable, or without the bones of the hand to capture (either hand's for ``Auto``)."""
        settings = scene.handmocap
        target = settings.target_object()
        if target is not None and settings.hand == "BOTH":
            raise KeyframeError(f"{target.name}: Both hands build a new rig per hand; choose New Rig as the target")
        if target is not None:
            _check_target(scene, target)
            check_hand_bones(target, ("right", "left") if settings.hand == "AUTO" else (settings.hand.lower(),))
        return cls(scene, target, settings.frame_offset, settings.root_motion, settings.key_settings())

    def check(self) -> None:
        """Raise ``KeyframeError`` when the target rig was deleted, or left the scene, since the capture started."""
        if self.target is not None:
            try:
                self.target.name  # noqa: B018  (a removed object raises ReferenceError)
            except ReferenceError:
                raise KeyframeError("the target rig was deleted during the capture; nothing was keyed") from None
            _check_target(self.scene, self.target)


def _check_target(scene: bpy.types.Scene, target: bpy.types.Object) -> None:
    if scene.objects.get(target.name) != target:
        raise KeyframeError(f"{target.name}: not in scene {scene.name!r} (deleted?); choose a rig in the scene")
    refuse_unwritable(target, KeyframeError)


_RUNNING: list[HANDMOCAP_OT_capture] = []
"""The modal captures in progress, so that disabling the add-on can stop them (Blender frees a running modal
operator whose class is unregistered without calling its ``cancel``)."""


def stop_running_captures() -> None:
    """Cancel every running modal capture, wait for its thread, and end its progress display; nothing is keyed."""
    for operator in list(_RUNNING):
        operator.cancel(bpy.context)


def _quiet(level: str, message: str) -> None:
    """Report for the source opened to count its frames: the capture gives its warnings when it opens it again."""
    log.debug("%s: %s", level, message)


def _object_mode_problem(context: bpy.types.Context) -> str:
    return "" if context.mode == "OBJECT" else "Switch to Object Mode first"


def _select(context: bpy.types.Context, rigs: tuple[bpy.types.Object, ...] | list[bpy.types.Object]) -> None:
    """Make ``rigs`` the only selected objects and the first the active one, where the view layer holds them."""
    rigs = [rig for rig in rigs if rig.name in context.view_layer.objects]
    if not rigs:
        return
    for obj in context.selected_objects:
        obj.select_set(False)
    for rig in rigs:
        rig.select_set(True)
    context.view_layer.objects.active = rigs[0]


class HANDMOCAP_OT_capture(bpy.types.Operator):  # noqa: N801  (Blender's class naming)
    """Capture the hand in the footage into a new action, on a new hand rig or on the chosen one"""

    bl_idname = "handmocap.capture"
    bl_label = "Capture"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012  (a class attribute Blender reads)

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        settings = context.scene.handmocap
        problem = _object_mode_problem(context) or settings.source_problem()
        if not problem and settings.target == "EXISTING" and settings.hand == "BOTH":
            problem = "Both hands build a new rig per hand: choose New Rig as the target"
        if not problem and settings.target == "EXISTING" and settings.target_rig is None:
            problem = "Choose the armature that gets the new action"
        if problem:
            cls.poll_message_set(problem)
        return not problem

    def execute(self, context: bpy.types.Context) -> set[str]:
        """The whole capture in this call: scripts, and Blender without a window (``bpy.app.background``), which
        runs ``execute()`` even for ``'INVOKE_DEFAULT'`` (there is no event to invoke with, and timers never fire).
        """
        job = self._new_job(context, ProgressLines(sys.stderr) if bpy.app.background else None)
        if job is None:
            return {"CANCELLED"}
        job.run()
        return self._finish(context, job)

    def invoke(self, context: bpy.types.Context, _event: bpy.types.Event) -> set[str]:
        """With a window: the capture runs in a thread while a timer updates the progress bar; Esc cancels."""
        job = self._new_job(context)
        if job is None:
            return {"CANCELLED"}
        window_manager = self._window_manager = context.window_manager
        self._job = job
        self._workspace = context.workspace
        self._timer = window_manager.event_timer_add(TIMER_SECONDS, window=context.window)
        window_manager.progress_begin(0.0, 1.0)
        window_manager.modal_handler_add(self)
        _RUNNING.append(self)
        job.start()
        self._show_progress(context)
        return {"RUNNING_MODAL"}

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        job = self._job
        if event.type == "ESC" and event.value == "PRESS":
            job.cancel()
        if event.type != "TIMER":
            return {"PASS_THROUGH"} if event.type in NAVIGATION_EVENTS else {"RUNNING_MODAL"}
        for level, message in job.messages():
            self.report({level}, message)
        if job.running:
            self._show_progress(context)
            return {"RUNNING_MODAL"}
        self._end_modal()
        return self._finish(context, job)

    def cancel(self, context: bpy.types.Context) -> None:
        """Blender ends the modal capture (a file is loaded, the window closes): stop the thread, keep nothing."""
        self._job.cancel()
        self._job.wait()
        self._end_modal()

    def _new_job(self, context: bpy.types.Context, progress: ProgressLines | None = None) -> CaptureJob | None:
        """A job for the scene's settings, or ``None`` after reporting why the settings are unusable (what
        ``apply_take`` would refuse only after the whole capture among them: the source is opened to count its
        frames); remembers the destination."""
        scene = context.scene
        settings = scene.handmocap
        try:
            self._destination = _Destination.chosen(scene)
            options = preferences.model_options(context)
            capture_settings = CaptureSettings(
                input=settings.source_path(),
                hand=settings.hand.lower(),
                frame_range=settings.frame_range(),
                fps=settings.source_fps(scene),
                smooth=settings.smooth,
                crop_views=int(settings.crop_views),
                threads=options.threads,
                provider=options.provider,
                precision=options.precision,
                detnet=options.detnet,
                iknet=options.iknet,
                hand_model=options.hand_model,
                detector=options.detector,
            )
            source = open_frame_source(
                capture_settings.input, capture_settings.frame_range, capture_settings.fps, report=_quiet
            )
            span = max(source.selected_count - 1, 0) * capture_settings.frame_range.step
            check_frame_span(self._destination.frame_offset, span)
        except USER_ERRORS as error:
            self.report({"ERROR"}, str(error))
            return None
        return CaptureJob(capture_settings, progress)

    def _show_progress(self, context: bpy.types.Context) -> None:
        job = self._job
        fraction = job.done / job.total if job.total else 0.0
        context.window_manager.progress_update(min(fraction, 1.0))
        frames = f"{job.done}/{job.total}" if job.total else f"{job.done}"
        state = "cancelling" if job.should_cancel() else "Esc to cancel"
        self._workspace.status_text_set(f"HandMocap: captured {frames} frames ({state})")

    def _end_modal(self) -> None:
        """Stop the timer and the progress display ``invoke`` started."""
        if self in _RUNNING:
            _RUNNING.remove(self)
        window_manager = self._window_manager
        window_manager.event_timer_remove(self._timer)
        window_manager.progress_end()
        self._workspace.status_text_set(None)

    def _finish(self, context: bpy.types.Context, job: CaptureJob) -> set[str]:
        """Report the job's messages and outcome; on success, write the animation where it was to go when the
        capture started (main thread only)."""
        for level, message in job.messages():
            self.report({level}, message)
        if isinstance(job.error, CaptureCancelledError):
            self.report({"WARNING"}, "Capture cancelled; the scene is unchanged")
            return {"CANCELLED"}
        if isinstance(job.error, USER_ERRORS):
            self.report({"ERROR"}, str(job.error))
            return {"CANCELLED"}
        if job.error is not None:
            raise job.error
        destination = self._destination
        try:
            destination.check()
            take = job.result
            targets = {} if destination.target is None else {take.sides[0]: destination.target}
            rigs = apply_take(
                destination.scene,
                take,
                targets,
                hand_model=job.hand_model,
                frame_offset=destination.frame_offset,
                root_motion=destination.root_motion,
                keys=destination.keys,
                report=lambda level, message: self.report({level}, message),
                wrist_at=tuple(destination.scene.cursor.location),
            )
        except USER_ERRORS as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        _select(context, rigs)
        placed = ", ".join(f"{rig.animation_data.action.name!r} on {rig.name}" for rig in rigs)
        actions = "actions" if len(rigs) > 1 else "action"
        self.report({"INFO"}, f"Captured {job.result.num_frames} frames into {actions} {placed}")
        log.info("captured %s into %s", job.settings.input, placed)
        return {"FINISHED"}


class HANDMOCAP_OT_build_rig(bpy.types.Operator):  # noqa: N801  (Blender's class naming)
    """Build an unanimated hand rig (armature, skinned mesh, shape keys) at the average hand shape"""

    bl_idname = "handmocap.build_rig"
    bl_label = "Build Rig"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012  (a class attribute Blender reads)

    hand: bpy.props.EnumProperty(
        name="Hand",
        items=(("RIGHT", "Right", "A right hand"), ("LEFT", "Left", "A left hand (the mirrored right one)")),
        default="RIGHT",
    )

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        problem = _object_mode_problem(context)
        if not problem and context.collection is None:
            problem = "There is no active collection to add the rig to"
        if problem:
            cls.poll_message_set(problem)
        return not problem

    def execute(self, context: bpy.types.Context) -> set[str]:
        hand = self.hand.lower()
        try:
            options = preferences.model_options(context)
            model = HandModel.load(options.hand_model) if options.hand_model else default_hand_model()
            rig = build_hand_rig(context.collection, model, np.zeros(model.num_betas), hand, rig_name(hand))
        except USER_ERRORS as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        _select(context, [rig])
        # The model's provenance (``HandModel.source``) is a paragraph; the report names the file when it is the user's.
        model_note = f", hand model {Path(options.hand_model).name}" if options.hand_model else ""
        self.report({"INFO"}, f"Built {rig.name} ({hand} hand{model_note})")
        return {"FINISHED"}
