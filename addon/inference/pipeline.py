"""One capture, start to finish: frames → crops → DetNet → shape fit → IKNet → filters → placement → result.

``run_capture(settings)`` is the single worker behind the command line, the tests and Blender's operator.
It keeps no global state: the caller passes ``report(level, message)`` for warnings, ``progress(done,
total)`` and ``should_cancel()`` (checked between frames), and gets a ``CaptureResult`` back; the files it
writes (``settings.output`` when it is ``.npz``, ``settings.overlay``) appear complete or not at all.

Per sequence:

1. frames stream from the source, are cropped and read by DetNet (``detection``: the palm detector where the
   tracker searches, tracking, crop views, left-hand mirroring, the ``auto`` hand choice; unreadable frames kept
   with zero confidence);
2. the whole sequence's joints are then in temporary files (float32, ≈ 0.5 kB per frame; frames are not kept);
3. β is fitted once from the bone-length ratios of the sequence (``shape_fit.fit_shape_to_sequence``);
4. IKNet maps each frame's joints (in the right-hand view), with the rest joints at β, to global rotations
   (a left hand's mirrored back, ``rotations.mirror_x``), made continuous in time;
5. a smoothing spline over the whole take (no lag) smooths pixels, joints and rotations, bridging the frames
   without a hand (``filters``; ``settings.smooth``, 0 turns it off);
6. the wrist is placed in the camera by a PnP solve with the known rotation (``placement``), and smoothed.

Every per-frame array, the result's among them (≈ 1.7 kB per frame, float64 as the ``.npz`` contract has it), is
kept in an unnamed temporary file (``core.disk_arrays``), and every step works a block of frames at a time
(``core.frame_blocks``; the spline a window at a time), releasing each block's pages after it: a capture's memory does
not grow with its length, only the temporary files and the system's page cache do. The result's arrays read like any
others.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core import filters, key_plan, kinematics, rotations
from ..core.assets import (
    DEFAULT_PRECISION,
    DETNET_PRECISIONS,
    HAND_MODEL,
    IKNET_MODEL,
    PALM_DETECTOR_MODEL,
    asset_path,
)
from ..core.atomic import StagedFiles, check_can_write, joining
from ..core.capture_result import MAX_FRAMES, CaptureResult
from ..core.disk_arrays import disk_array
from ..core.errors import HandMocapError
from ..core.frame_blocks import frame_blocks, gathered
from ..core.hand_model import HandModel, default_hand_model
from ..core.shape_fit import fit_shape_to_sequence
from ..core.skeleton import NUM_JOINTS
from ..core.take import Take
from .crop_views import CROP_VIEW_COUNTS, CROP_VIEWS, DEFAULT_CROP_VIEWS
from .detection import SequenceDetections, detect_sequence
from .frame_source import FrameRange, FrameSource, open_frame_source
from .overlay import CODECS, write_overlay
from .palm_detector import PalmDetector
from .placement import focal_from_fov, place_wrist
from .report import CaptureCancelledError, Progress, Report, ShouldCancel, log_report, never_cancel, no_progress
from .runners import DetNetRunner, IKNetRunner
from .timing import StageTimes
from .tracker import CropBox, TrackerSettings
from .two_hands import detect_hands

log = logging.getLogger(__name__)

HAND_CHOICES: tuple[str, ...] = ("right", "left", "auto", "both")
CROP_CHOICES: tuple[str, ...] = ("track", "full")
BLENDER_FORMATS: tuple[str, ...] = (".blend", ".fbx", ".bvh")
MAX_BOX_TO_FRAME = 2.0
"""Largest start box side, in frame sides (the longer one): twice the frame already crops all of it with a margin,
and a larger box only costs memory (the first crop is cut at the box's size before it is scaled down)."""


class CaptureSettingsError(HandMocapError, ValueError):
    """A capture setting is out of range or names an unsupported output."""


@dataclass(frozen=True)
class CaptureSettings:
    """Every input of one capture.

    Attributes:
        input: a video file, an image file or a folder of images.
        output: where to save the result (``None``: only return it). ``run_capture`` writes ``.npz`` itself;
            ``.blend``/``.fbx``/``.bvh`` are accepted for callers with Blender, which write them from the returned
            result with ``addon.blender.output.save_capture_output`` (as the command line does).
        overlay: where to write a preview video with the skeleton drawn (``None``: none).
        hand: ``"right"``, ``"left"``, ``"auto"`` (decided once per sequence from DetNet's confidence) or ``"both"``
            (each hand the footage shows, ``capture_take``).
        box: ``(x, y, w, h)`` original-frame pixels around the hand in the first frame (``None``: search).
        crop: ``"track"`` (a box following the hand) or ``"full"`` (each whole frame, for pre-cropped footage).
        frame_range: which source frames to use.
        fps: frames per second instead of the file's.
        smooth: smoothing strength in [0, 1] (``filters.cutoff_for_strength``; 0 = off).
        focal: focal length, pixels (``None``: ``placement.DEFAULT_FOV_DEGREES``).
        threads: onnxruntime intra-op threads (0: its default, one per core).
        provider: ``"cpu"`` or ``"cuda"``.
        precision: which bundled DetNet reads the crops, ``"int8"`` or ``"fp32"`` (``DETNET_PRECISIONS``); a
            ``detnet`` file replaces either.
        detnet, iknet, hand_model, detector: model files instead of the bundled ones (``detector``: the palm
            detector).
        palm_detection: whether the tracker's searches try the palm detector's hands first (else only boxes near
            the last hand and a grid, each read by DetNet).
        tracker: how the crop follows the hand.
        auto_hand_frames: readable frames both views are run on when ``hand="auto"``.
        batch_size: frames per DetNet call with ``crop="full"``.
        crop_views: DetNet views of each crop, 1, 3 or 5 (``crop_views.CROP_VIEWS``: the crop, then turned and
            zoomed copies, combined by the median; each view costs one more DetNet run).
    """

    input: Path
    output: Path | None = None
    overlay: Path | None = None
    hand: str = "right"
    box: tuple[int, int, int, int] | None = None
    crop: str = "track"
    frame_range: FrameRange = field(default_factory=FrameRange)
    fps: float | None = None
    smooth: float = filters.DEFAULT_SMOOTH
    focal: float | None = None
    threads: int = 0
    provider: str = "cpu"
    precision: str = DEFAULT_PRECISION
    detnet: Path | None = None
    iknet: Path | None = None
    hand_model: Path | None = None
    detector: Path | None = None
    palm_detection: bool = True
    tracker: TrackerSettings = field(default_factory=TrackerSettings)
    auto_hand_frames: int = 10
    batch_size: int = 8
    crop_views: int = DEFAULT_CROP_VIEWS

    def __post_init__(self) -> None:
        if self.hand not in HAND_CHOICES:
            raise CaptureSettingsError(f"hand is {self.hand!r}; expected one of {', '.join(HAND_CHOICES)}")
        if self.crop not in CROP_CHOICES:
            raise CaptureSettingsError(f"crop is {self.crop!r}; expected one of {', '.join(CROP_CHOICES)}")
        if self.box is not None and (len(self.box) != 4 or self.box[2] <= 0 or self.box[3] <= 0):
            raise CaptureSettingsError(f"box {self.box}: expected x, y, width, height with width and height > 0")
        if self.box is not None and self.crop == "full":
            raise CaptureSettingsError(f"box {self.box}: a start box is for crop 'track'; 'full' reads whole frames")
        if self.hand == "both" and self.crop == "full":
            raise CaptureSettingsError("hand 'both' follows each hand in its own crop; crop 'full' reads one hand")
        if self.hand == "both" and self.box is not None:
            raise CaptureSettingsError(f"box {self.box}: a start box is one hand's; hand 'both' finds both itself")
        if not 0.0 <= self.smooth <= 1.0:
            raise CaptureSettingsError(f"smooth is {self.smooth}; expected a strength in [0, 1]")
        if self.focal is not None and not (np.isfinite(self.focal) and self.focal > 0.0):
            raise CaptureSettingsError(f"focal is {self.focal}; expected a length in pixels > 0")
        if self.threads < 0 or self.batch_size < 1 or self.auto_hand_frames < 1:
            raise CaptureSettingsError("threads must be ≥ 0, batch_size and auto_hand_frames ≥ 1")
        if self.precision not in DETNET_PRECISIONS:
            raise CaptureSettingsError(
                f"precision is {self.precision!r}; expected one of {', '.join(DETNET_PRECISIONS)}"
            )
        if self.crop_views not in CROP_VIEW_COUNTS:
            counts = ", ".join(map(str, CROP_VIEW_COUNTS))
            raise CaptureSettingsError(f"crop_views is {self.crop_views}; expected one of {counts}")
        if self.output is not None and Path(self.output).suffix.lower() not in (".npz", *BLENDER_FORMATS):
            raise CaptureSettingsError(f"{self.output}: results are written as .npz, .blend, .fbx or .bvh")
        if self.overlay is not None and Path(self.overlay).suffix.lower() not in CODECS:
            raise CaptureSettingsError(f"{self.overlay}: preview videos are {', '.join(CODECS)}")
        self._check_outputs()

    def detnet_file(self) -> Path:
        """The DetNet file the capture reads: ``detnet``, else the bundled one of ``precision``."""
        return Path(self.detnet) if self.detnet else asset_path(DETNET_PRECISIONS[self.precision])

    def _check_outputs(self) -> None:
        """Each output goes into an existing folder that takes new files, is not a folder, and is none of the capture's
        inputs (the footage and the model files, bundled ones included) under any name: a link, or another case on
        such file systems. Checked here, before any work, so that a long capture does not end in a refusal.

        (The result and the preview cannot be one file: their suffixes differ.)
        """
        outputs = [Path(path) for path in (self.output, self.overlay) if path is not None]
        for output in outputs:
            if not output.parent.is_dir():
                raise CaptureSettingsError(f"{output}: folder {output.parent} does not exist")
            if output.is_dir():
                raise CaptureSettingsError(f"{output}: is a folder; name a file to write")
            try:
                check_can_write(output)
            except OSError as error:
                raise CaptureSettingsError(
                    f"{output}: folder {output.parent} is not writable ({error.strerror or error})"
                ) from None
        models = (
            (self.detnet, DETNET_PRECISIONS[self.precision]),
            (self.iknet, IKNET_MODEL),
            (self.hand_model, HAND_MODEL),
            (self.detector, PALM_DETECTOR_MODEL),
        )
        inputs = [Path(self.input), *(Path(named) if named else _bundled(asset) for named, asset in models)]
        for output in filter(Path.exists, outputs):
            overwritten = [path for path in inputs if path is not None and path.exists() and output.samefile(path)]
            if overwritten:
                raise CaptureSettingsError(f"{output}: would overwrite the capture's input {overwritten[0]}")


def _bundled(asset: str) -> Path | None:
    """A bundled asset's path (``assets.IKNET_MODEL`` …), ``None`` where it is missing."""
    try:
        return asset_path(asset)
    except FileNotFoundError:
        return None


@dataclass(frozen=True)
class CaptureModels:
    """The loaded models of a capture; load once and pass to several ``run_capture`` calls to reuse sessions."""

    detnet: DetNetRunner
    iknet: IKNetRunner
    hand_model: HandModel
    detector: PalmDetector | None = None

    @classmethod
    def load(cls, settings: CaptureSettings) -> CaptureModels:
        """The models ``settings`` names (the bundled ones by default) on its provider and threads."""
        detector = None
        if settings.palm_detection:
            detector = PalmDetector(settings.detector, settings.provider, settings.threads)
        return cls(
            DetNetRunner(settings.detnet_file(), settings.provider, settings.threads),
            IKNetRunner(settings.iknet, settings.provider, settings.threads),
            HandModel.load(settings.hand_model) if settings.hand_model else default_hand_model(),
            detector,
        )


def _start_box(settings: CaptureSettings, image_size: tuple[int, int]) -> CropBox | None:
    if settings.box is None:
        return None
    x, y, w, h = settings.box
    width, height = image_size
    if x >= width or y >= height or x + w <= 0 or y + h <= 0:
        raise CaptureSettingsError(f"box {settings.box} lies outside the {width} x {height} frame of {settings.input}")
    if max(w, h) > MAX_BOX_TO_FRAME * max(width, height):
        raise CaptureSettingsError(
            f"box {settings.box} is over {MAX_BOX_TO_FRAME:g} times the {width} x {height} frame of {settings.input}"
        )
    return CropBox.around(x + (w - 1) / 2, y + (h - 1) / 2, max(w, h))


def run_capture(
    settings: CaptureSettings,
    report: Report = log_report,
    progress: Progress = no_progress,
    should_cancel: ShouldCancel = never_cancel,
    times: StageTimes | None = None,
    models: CaptureModels | None = None,
    outputs: StagedFiles | None = None,
) -> CaptureResult:
    """Capture the hand in ``settings.input`` (see the module docstring for the steps).

    Args:
        settings: the capture's inputs.
        report: receives ``("WARNING", message)`` for skipped frames and ``("INFO", message)`` notes.
        progress: called after each source frame with ``(done, expected total or None)``.
        should_cancel: checked between frames; ``True`` raises ``CaptureCancelledError`` and writes nothing.
        times: accumulates seconds per stage (for ``handmocap bench``).
        models: loaded models to reuse (``CaptureModels.load(settings)`` when omitted).
        outputs: staged files to write ``settings.output`` (``.npz``) and ``settings.overlay`` into, for a caller
            that writes more files with them and commits them all together (the command line's Blender output);
            when omitted they are committed here, together, once both are whole.

    Raises:
        HandMocapError: unreadable input, a model that breaks its contract, a setting out of range, or
            ``CaptureCancelledError``; the message names the file.
    """
    if settings.hand == "both":
        raise CaptureSettingsError(f"{settings.input}: hand 'both' captures a take of two hands: use capture_take")
    times = times or StageTimes()
    source = _open_source(settings, report)
    models = models or CaptureModels.load(settings)
    found = detect_sequence(
        source,
        models.detnet,
        models.detector,
        hand=settings.hand,
        crop=settings.crop,
        start=_start_box(settings, source.image_size),
        tracker_settings=settings.tracker,
        batch_size=settings.batch_size,
        auto_hand_frames=settings.auto_hand_frames,
        report=report,
        progress=progress,
        should_cancel=should_cancel,
        times=times,
        crop_views=CROP_VIEWS[: settings.crop_views],
    )
    _report_lost_hand(settings, found.confidence, report)
    result = _hand_result(settings, source, models.hand_model, models.iknet, found, None, times)
    _write_outputs(settings, result, should_cancel, times, outputs)
    return result


def capture_take(
    settings: CaptureSettings,
    report: Report = log_report,
    progress: Progress = no_progress,
    should_cancel: ShouldCancel = never_cancel,
    times: StageTimes | None = None,
    models: CaptureModels | None = None,
    outputs: StagedFiles | None = None,
) -> Take:
    """Capture the hand or hands ``settings.hand`` names as a ``Take``: ``run_capture``'s one hand, or with
    ``"both"`` each hand the footage shows (``two_hands``: a track per side, absent frames marked), each through the
    same steps; arguments and errors as for ``run_capture``, the ``.npz`` written in the take's layout
    (``core.take``).

    Raises:
        HandMocapError: as ``run_capture``, and when no hand is found on any frame.
    """
    if settings.hand != "both":
        return Take((run_capture(settings, report, progress, should_cancel, times, models, outputs),))
    times = times or StageTimes()
    source = _open_source(settings, report)
    models = models or CaptureModels.load(settings)
    tracks = detect_hands(
        source,
        models.detnet,
        models.detector,
        tracker_settings=settings.tracker,
        report=report,
        progress=progress,
        should_cancel=should_cancel,
        times=times,
        crop_views=CROP_VIEWS[: settings.crop_views],
    )
    hands = tuple(
        _hand_result(settings, source, models.hand_model, models.iknet, track.detections, track.present, times)
        for track in tracks.values()
    )
    take = Take(hands)
    _report_hands(settings, take, report)
    _write_outputs(settings, take, should_cancel, times, outputs)
    return take


def _open_source(settings: CaptureSettings, report: Report) -> FrameSource:
    """The capture's frames, refused when the range selects more than a capture holds."""
    source = open_frame_source(settings.input, settings.frame_range, settings.fps, report)
    if source.selected_count > MAX_FRAMES:  # as the header counts them: refused before, not after, the capture
        raise CaptureSettingsError(
            f"{settings.input}: the range selects {source.selected_count} frames, over the {MAX_FRAMES} a capture "
            "holds; capture it in parts with --start and --end"
        )
    return source


def _write_outputs(
    settings: CaptureSettings,
    result: CaptureResult | Take,
    should_cancel: ShouldCancel,
    times: StageTimes,
    outputs: StagedFiles | None,
) -> None:
    """Write ``settings.output`` (``.npz``) and ``settings.overlay`` together, or neither; earlier files stay until
    both new ones are whole."""
    if should_cancel():
        raise CaptureCancelledError(f"{settings.input}: capture cancelled")
    with joining(outputs) as files:
        if settings.output is not None and Path(settings.output).suffix.lower() == ".npz":
            with times.stage("save"):
                result.save(settings.output, files)
        if settings.overlay is not None:
            with times.stage("overlay"):
                replay = open_frame_source(settings.input, settings.frame_range, settings.fps, report=_quiet)
                write_overlay(replay.frames(), result, settings.overlay, should_cancel, files)


def _report_hands(settings: CaptureSettings, take: Take, report: Report) -> None:
    """One line per hand of a two-hand capture: the frames it was in view, and its absent stretches; a warning for a
    side found on no frame."""
    for side in ("right", "left"):
        if side not in take.sides:
            report("WARNING", f"{settings.input}: no {side} hand found on any frame; the take holds the {take.label}")
            continue
        present = take[side].present
        absent = key_plan.stretches(~present)
        frames = take.frame_index
        spans = ", ".join(f"{frames[a]}" if a == b else f"{frames[a]}-{frames[b]}" for a, b in absent)
        line = f"{settings.input}: {side} hand in view on {int(present.sum())} of {len(present)} frames"
        report("INFO", line + (f"; absent on frames {spans}" if spans else ""))


def _hand_result(
    settings: CaptureSettings,
    source: FrameSource,
    model: HandModel,
    iknet: IKNetRunner,
    found: SequenceDetections,
    present: np.ndarray | None,
    times: StageTimes,
) -> CaptureResult:
    """One hand's ``CaptureResult`` from DetNet's joints (steps 3 to 6 of the module docstring).

    Args:
        present: ``(T,)`` the frames with the hand (a hand of ``capture_take``'s two), or ``None`` (every frame): the
            shape is fitted from those frames only, the filters run over each stretch of them on its own, and the
            others keep zero confidence and the values of the nearest frame with the hand.
    """
    frame_index, mirrored, count = found.frame_index, found.hand == "left", len(found.frame_index)
    seen = found.readable if present is None else found.readable & present
    with times.stage("shape"):
        fitted = (found.xyz, found.confidence)
        if not seen.all():
            fitted = tuple(gathered(values, np.flatnonzero(seen)) for values in fitted)
        beta = fit_shape_to_sequence(model, *fitted)
        rest_joints = model.rest_joints(beta)
    # The result's arrays, float64 as its contract has it, on disk; the stages below fill and filter them in place.
    uv, xyz = disk_array((count, NUM_JOINTS, 2)), disk_array((count, NUM_JOINTS, 3))
    confidence, quat = disk_array((count, NUM_JOINTS)), disk_array((count, NUM_JOINTS, 4))
    for part in frame_blocks(count, found.uv, found.xyz, found.confidence, uv, xyz, confidence):
        uv[part], xyz[part], confidence[part] = found.uv[part], found.xyz[part], found.confidence[part]
    with times.stage("iknet"):
        mirror = np.array([-1.0, 1.0, 1.0]) if mirrored else np.ones(3)
        for part in frame_blocks(count, xyz, quat):
            chunk = iknet(kinematics.iknet_input(xyz[part] * mirror, rest_joints))
            quat[part] = rotations.canonical(rotations.mirror_x(chunk) if mirrored else chunk)
        rotations.make_sequence_continuous(quat)
    frame_time = source.frame_times(frame_index)  # a variable-rate video's timestamps, else None
    seconds = frame_index / source.fps if frame_time is None else frame_time
    stretches = [slice(None)] if present is None else [slice(a, b + 1) for a, b in key_plan.stretches(present)]
    focal = settings.focal or focal_from_fov(source.image_size)
    root = np.zeros((count, 3))
    found_hand = _found_hand(settings, confidence)
    for part in stretches:
        with times.stage("filter"):
            _smooth(uv[part], xyz[part], quat[part], seconds[part], found_hand[part], settings.smooth)
        with times.stage("placement"):
            root[part] = _place(
                uv[part],
                xyz[part],
                confidence[part],
                rest_joints,
                source.image_size,
                focal,
                found_hand[part],
                settings.smooth,
                seconds[part],
            )
    if present is not None:
        held = _nearest(present)
        uv, xyz, quat, confidence = (gathered(values, held) for values in (uv, xyz, quat, confidence))
        root = root[held]
        for part in frame_blocks(count, confidence):
            confidence[part][~present[part]] = 0.0
    return CaptureResult(
        joints_uv=uv,
        joints_xyz=xyz,
        quat_global=quat,
        beta=beta,
        confidence=confidence,
        frame_index=frame_index,
        fps=source.fps,
        image_size=source.image_size,
        hand=found.hand,
        root_cam=root,
        source=str(settings.input),
        focal=focal,
        frame_time=frame_time,
        present=present,
    )


def _nearest(present: np.ndarray) -> np.ndarray:
    """``(T,)`` for each frame the index of the nearest frame with ``present`` (itself where it is; the earlier of
    two as near); all frames where none is."""
    positions = np.arange(len(present))
    if not present.any():
        return positions
    seen = np.flatnonzero(present)
    after = np.clip(np.searchsorted(seen, positions), 0, len(seen) - 1)
    before = np.clip(after - 1, 0, len(seen) - 1)
    return np.where(np.abs(seen[before] - positions) <= np.abs(seen[after] - positions), seen[before], seen[after])


def _found_hand(settings: CaptureSettings, confidence: np.ndarray) -> np.ndarray:
    """``(T,)`` bool: the frames whose ``(T, 21)`` confidences say a hand is there (``TrackerSettings.found_hand``),
    read a block at a time."""
    found = np.empty(len(confidence), dtype=bool)
    for part in frame_blocks(len(confidence), confidence):
        found[part] = settings.tracker.found_hand(confidence[part])
    return found


def _report_lost_hand(settings: CaptureSettings, confidence: np.ndarray, report: Report) -> None:
    """Warn how many frames' ``(T, 21)`` confidences say no hand (``TrackerSettings.found_hand``; unreadable frames,
    whose confidence is zero, among them)."""
    lost = int(np.sum(~_found_hand(settings, confidence)))
    if lost:
        report(
            "WARNING",
            f"{settings.input}: no hand found in {lost} of {len(confidence)} frames (mean joint confidence "
            f"below {settings.tracker.min_confidence:g}); their joints may be wrong",
        )


def _smooth(
    uv: np.ndarray, xyz: np.ndarray, quat: np.ndarray, seconds: np.ndarray, found: np.ndarray, strength: float
) -> None:
    """Pixels, joints and rotations smoothed in place at ``strength`` (unchanged at 0), the ``(T,)`` frames not
    ``found`` bridged (``filters``)."""
    if strength == 0.0 or len(seconds) < 2:
        return
    filters.smooth_track(uv, seconds, found, filters.cutoff_for_strength(filters.PIXEL_CUTOFF, strength))
    filters.smooth_track(xyz, seconds, found, filters.cutoff_for_strength(filters.JOINT_CUTOFF, strength))
    filters.smooth_bone_rotations(quat, seconds, found, filters.cutoff_for_strength(filters.ROTATION_CUTOFF, strength))


def _place(
    uv: np.ndarray,
    xyz: np.ndarray,
    confidence: np.ndarray,
    rest_joints: np.ndarray,
    image_size: tuple[int, int],
    focal: float,
    found: np.ndarray,
    smooth: float,
    seconds: np.ndarray,
) -> np.ndarray:
    """``root_cam`` ``(T, 3)``: the PnP wrist position through a pinhole of ``focal`` pixels, smoothed like the rest
    (``filters.smooth_wrist_position``)."""
    length = float(kinematics.reference_length(rest_joints))
    root = np.empty((len(uv), 3))
    for part in frame_blocks(len(uv), uv, xyz, confidence):
        root[part] = place_wrist(uv[part], xyz[part], length, image_size, focal, confidence[part])
    if smooth == 0.0 or len(seconds) < 2:
        return root
    ray, depth = (filters.cutoff_for_strength(cutoff, smooth) for cutoff in (filters.RAY_CUTOFF, filters.DEPTH_CUTOFF))
    return filters.smooth_wrist_position(root, seconds, found, ray, depth)


def _quiet(level: str, message: str) -> None:
    """Report for the overlay's second pass over the source: its warnings were given on the first."""
    log.debug("%s: %s", level, message)
