"""Every frame of a sequence through DetNet: crops, the tracker, left-hand mirroring and the ``auto`` hand choice.

Per frame the crop is the tracked square box (``crop="track"``) or the whole frame (``crop="full"``, several
frames per DetNet call). DetNet reads every crop through ``crop_views`` (the crop and turned, zoomed copies of
it, combined by the median; the confidence is the crop's own). A left hand's crop is mirrored before DetNet and
the answer mirrored back (crop u → 127 − u, x → −x), so every value recorded here is in the true image and
camera frame. With
``hand="auto"`` both views run on the first ``auto_hand_frames`` readable frames and the one DetNet is more
confident in is kept. A frame the source could not read is reported and kept in time with zero confidence,
holding the pose of the previous readable frame (the next one, at the start).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from ..core.errors import HandMocapError
from ..core.skeleton import NUM_JOINTS
from .crop_views import CROP_VIEWS, CropView, detect_views
from .frame_source import Frame, FrameSource
from .report import CaptureCancelledError, Progress, Report, ShouldCancel
from .runners import Detections, DetNetRunner
from .timing import StageTimes
from .tracker import CROP_SIZE, CropBox, HandTracker, TrackerSettings

log = logging.getLogger(__name__)

Detect = Callable[[np.ndarray], Detections]
"""DetNet over ``(n, 128, 128, 3)`` uint8 crops: the runner itself or its ``crop_views.detect_views``."""


@dataclass(frozen=True)
class SequenceDetections:
    """DetNet's joints for every selected frame, in frame order.

    Attributes:
        hand: the view kept, ``"right"`` or ``"left"``.
        frame_index: ``(T,)`` source frame numbers.
        uv: ``(T, 21, 2)`` original-frame pixels.
        xyz: ``(T, 21, 3)`` DetNet's normalised joints, true (unmirrored) camera axes.
        confidence: ``(T, 21)``; zero on unreadable frames.
        readable: ``(T,)`` whether the frame could be read (unreadable ones hold a neighbour's uv and xyz).
    """

    hand: str
    frame_index: np.ndarray
    uv: np.ndarray
    xyz: np.ndarray
    confidence: np.ndarray
    readable: np.ndarray


@dataclass
class _View:
    """One hand view of the sequence (right, or left through the mirror) with its tracker and per-frame joints."""

    hand: str
    tracker: HandTracker | None
    index: list[int] = field(default_factory=list)
    uv: list[np.ndarray] = field(default_factory=list)
    xyz: list[np.ndarray] = field(default_factory=list)
    confidence: list[np.ndarray] = field(default_factory=list)

    @property
    def mirror(self) -> bool:
        return self.hand == "left"

    def mean_confidence(self) -> float:
        return float(np.mean(self.confidence)) if self.confidence else 0.0


def _detect(view: _View, images: list[np.ndarray], indices: list[int], detnet: Detect, times: StageTimes) -> None:
    """Run DetNet for a batch of frames in one view and record the joints in the true image and camera frame.

    With a tracker, the batch is one frame (the next box depends on it) and is cropped with the tracker's box or,
    when it needs one, found by a search (``_search``); without one, each frame is cropped whole.
    """
    if view.tracker is None:
        with times.stage("crop"):
            boxes = [CropBox.full_frame((images[0].shape[1], images[0].shape[0]))] * len(images)
            crops = np.stack([box.extract(image) for box, image in zip(boxes, images, strict=True)])
        uv, xyz, confidence = _run_detnet(detnet, crops, view.mirror, times)
        per_frame = zip(indices, boxes, uv, xyz, confidence, strict=True)
        rows = [(index, box.to_frame(u), x, c) for index, box, u, x, c in per_frame]
    else:
        searched = view.tracker.needs_search
        if searched:
            boxes, uv, xyz, confidence = _search(view.tracker, images[0], view.mirror, detnet, times)
        else:
            with times.stage("crop"):
                boxes = [view.tracker.box]
                crops = boxes[0].extract(images[0])[None]
            uv, xyz, confidence = _run_detnet(detnet, crops, view.mirror, times)
        best = int(np.argmax(confidence.mean(axis=1)))
        uv_frame = boxes[best].to_frame(uv[best])
        view.tracker.update(boxes[best], uv_frame, confidence[best], searched=searched)
        rows = [(indices[0], uv_frame, xyz[best], confidence[best])]
    for index, frame_uv, frame_xyz, frame_confidence in rows:
        view.index.append(index)
        view.uv.append(frame_uv)
        view.xyz.append(frame_xyz)
        view.confidence.append(frame_confidence.astype(np.float64))


def _run_detnet(
    detnet: Detect, crops: np.ndarray, mirror: bool, times: StageTimes
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """DetNet on ``(n, 128, 128, 3)`` uint8 RGB crops of the true image → uv ``(n, 21, 2)`` crop pixels, xyz
    ``(n, 21, 3)`` normalised camera axes, confidence ``(n, 21)``; a left hand's crops (``mirror``) go in mirrored
    and the answers are mirrored back."""
    if mirror:
        crops = crops[:, :, ::-1]
    with times.stage("detnet"):
        found = detnet(crops)
    times.detnet_crops += len(crops)
    uv, xyz = found.uv.astype(np.float64), found.xyz.astype(np.float64)
    if mirror:
        uv[..., 0] = (CROP_SIZE - 1) - uv[..., 0]
        xyz[..., 0] = -xyz[..., 0]
    return uv, xyz, found.confidence


def _search(
    tracker: HandTracker, image: np.ndarray, mirror: bool, detnet: Detect, times: StageTimes
) -> tuple[list[CropBox], np.ndarray, np.ndarray, np.ndarray]:
    """The tracker's search of one ``(H, W, 3)`` frame: its ``search_stages`` in turn, each stage's boxes and its
    ``search_refinements`` most confident answers cropped again around the joints found in them
    (``HandTracker.joint_crop``: a hand a box holds off-centre or small is then framed as the tracker frames it,
    where DetNet is most sure of it; a re-crop already tried is not run again), until the most confident answer
    so far is confident.

    Returns every box tried and its ``_run_detnet`` answers (uv ``(n, 21, 2)`` crop pixels, xyz ``(n, 21, 3)``,
    confidence ``(n, 21)``).
    """
    times.searches += 1
    boxes: list[CropBox] = []
    answers: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def try_boxes(candidates: list[CropBox]) -> tuple[np.ndarray, np.ndarray]:
        with times.stage("crop"):
            crops = np.stack([box.extract(image) for box in candidates])
        answers.append(_run_detnet(detnet, crops, mirror, times))
        boxes.extend(candidates)
        return answers[-1][0], answers[-1][2]

    refinements = max(0, tracker.settings.search_refinements)
    for stage in tracker.search_stages():
        uv, confidence = try_boxes(stage)
        order = np.argsort(-confidence.mean(axis=1), kind="stable")[:refinements]
        recrops = dict.fromkeys(tracker.joint_crop(stage[k].to_frame(uv[k])) for k in order)
        recrops = [box for box in recrops if box not in boxes]
        if recrops:
            try_boxes(recrops)
        confidence = np.concatenate([answer[2] for answer in answers])
        if tracker.is_confident(confidence[int(np.argmax(confidence.mean(axis=1)))]):
            break
    uv, xyz, confidence = (np.concatenate([answer[k] for answer in answers]) for k in range(3))
    return boxes, uv, xyz, confidence


def detect_sequence(
    source: FrameSource,
    detnet: DetNetRunner,
    *,
    hand: str,
    crop: str,
    start: CropBox | None,
    tracker_settings: TrackerSettings,
    batch_size: int,
    auto_hand_frames: int,
    report: Report,
    progress: Progress,
    should_cancel: ShouldCancel,
    times: StageTimes,
    crop_views: tuple[CropView, ...] = CROP_VIEWS,
) -> SequenceDetections:
    """Every selected frame of ``source`` through DetNet (module docstring).

    Args:
        hand: ``"right"``, ``"left"`` or ``"auto"``.
        crop: ``"track"`` or ``"full"``.
        start: the first frame's box for the tracker (``None``: search).
        batch_size: frames per DetNet call with ``crop="full"``.
        auto_hand_frames: readable frames both views run on with ``hand="auto"``.
        crop_views: the test-time views of each crop (``crop_views.CROP_VIEWS[:1]``: the crop alone).

    Raises:
        CaptureCancelledError: ``should_cancel()`` returned ``True`` (checked before each frame).
        HandMocapError: the source ends before the range's first frame, or no selected frame could be read.
    """
    hands = ("right", "left") if hand == "auto" else (hand,)
    detect = partial(detect_views, detnet, views=crop_views)

    def tracker() -> HandTracker | None:
        return HandTracker(source.image_size, tracker_settings, start) if crop == "track" else None

    views = [_View(name, tracker()) for name in hands]
    batch = 1 if crop == "track" else batch_size
    pending: list[Frame] = []
    missing: list[int] = []
    total = source.selected_count or None
    done = 0

    def flush() -> None:
        nonlocal views
        if not pending:
            return
        for view in views:
            _detect(view, [f.image for f in pending], [f.index for f in pending], detect, times)
        pending.clear()
        if len(views) > 1 and len(views[0].index) >= auto_hand_frames:
            views = [_decide_hand(views, report)]

    frames = source.frames(should_cancel)
    while True:
        if should_cancel():
            raise CaptureCancelledError(f"{source.path}: capture cancelled")
        with times.stage("decode"):
            frame = next(frames, None)
        if frame is None:
            break
        if frame.image is None:
            report("WARNING", f"{frame.problem}; skipped (zero confidence)")
            missing.append(frame.index)
        else:
            pending.append(frame)
            if len(pending) >= batch:
                flush()
        done += 1
        progress(done, total)
    flush()
    if not done:
        first, count = source.frame_range.start, source.frame_count
        raise HandMocapError(f"{source.path}: no frame from frame {first} on (the file states {count} frames)")
    view = views[0] if len(views) == 1 else _decide_hand(views, report)
    if not view.index:
        raise HandMocapError(f"{source.path}: none of the selected frames could be read")
    return _assemble(view, missing)


def _decide_hand(views: list[_View], report: Report) -> _View:
    best = max(views, key=lambda view: view.mean_confidence())
    scores = ", ".join(f"{view.hand} {view.mean_confidence():.3f}" for view in views)
    report("INFO", f"hand auto: {best.hand} (mean confidence over {len(best.index)} frames: {scores})")
    return best


def _assemble(view: _View, missing: list[int]) -> SequenceDetections:
    """Per-frame arrays in frame order, unreadable frames holding the nearest earlier (else later) readable pose."""
    index = np.array(view.index + missing, dtype=np.int64)
    readable = np.arange(len(index)) < len(view.index)
    uv = np.concatenate((np.array(view.uv), np.zeros((len(missing), NUM_JOINTS, 2))))
    xyz = np.concatenate((np.array(view.xyz), np.zeros((len(missing), NUM_JOINTS, 3))))
    confidence = np.concatenate((np.array(view.confidence), np.zeros((len(missing), NUM_JOINTS))))
    order = np.argsort(index, kind="stable")
    index, readable, uv, xyz, confidence = index[order], readable[order], uv[order], xyz[order], confidence[order]
    positions = np.arange(len(index))
    held = np.maximum.accumulate(np.where(readable, positions, -1))
    held = np.where(held < 0, np.argmax(readable), held)
    return SequenceDetections(view.hand, index, uv[held], xyz[held], confidence, readable)
