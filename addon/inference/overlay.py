"""A preview video of a capture: each source frame with the captured 2D skeleton drawn on it, for checking by eye.

One output frame per ``CaptureResult`` entry (frames the source could not read come out black with a note),
at the result's fps (a take of two hands, ``core.take``, gets both skeletons, each on its frames in view), written
to a temporary file beside the target and renamed when complete; OpenCV's writer says nothing when the disk fills
up, so the file is opened again and its last frame read before it counts as written. Bones are coloured by finger;
joints below ``LOW_CONFIDENCE`` are drawn grey.
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from ..core.atomic import StagedFiles, joining
from ..core.capture_result import CaptureResult
from ..core.disk_arrays import release
from ..core.errors import HandMocapError
from ..core.frame_blocks import BLOCK_FRAMES
from ..core.skeleton import JOINTS
from ..core.take import Take
from .frame_source import Frame
from .report import CaptureCancelledError, ShouldCancel, never_cancel

log = logging.getLogger(__name__)

CODECS: dict[str, str] = {".mp4": "mp4v", ".m4v": "mp4v", ".mov": "mp4v", ".mkv": "mp4v", ".avi": "MJPG"}
"""FourCC per container suffix (codecs that OpenCV's bundled FFmpeg can encode)."""

LOW_CONFIDENCE = 0.3

FINGER_COLOURS: dict[str | None, tuple[int, int, int]] = {
    None: (255, 255, 255),
    "thumb": (230, 60, 60),
    "index": (240, 200, 40),
    "middle": (60, 200, 80),
    "ring": (60, 140, 240),
    "little": (200, 80, 220),
}
"""RGB colour of each finger's bones and joints (the wrist: white)."""

_GREY = (128, 128, 128)


class OverlayError(HandMocapError, ValueError):
    """The preview video cannot be written; the message names the file."""


def draw_skeleton(image: np.ndarray, uv: np.ndarray, confidence: np.ndarray) -> np.ndarray:
    """A copy of ``(H, W, 3)`` RGB uint8 ``image`` with ``(21, 2)`` joint pixels drawn as a coloured skeleton."""
    canvas = image.copy()
    thickness = max(1, round(min(image.shape[:2]) / 240))
    points = np.round(uv).astype(np.int32)
    for joint in JOINTS[1:]:
        low = min(confidence[joint.index], confidence[joint.parent]) < LOW_CONFIDENCE
        colour = _GREY if low else FINGER_COLOURS[joint.finger]
        start, end = tuple(int(v) for v in points[joint.parent]), tuple(int(v) for v in points[joint.index])
        cv2.line(canvas, start, end, colour, thickness, cv2.LINE_AA)
    for joint in JOINTS:
        colour = _GREY if confidence[joint.index] < LOW_CONFIDENCE else FINGER_COLOURS[joint.finger]
        centre = tuple(int(v) for v in points[joint.index])
        cv2.circle(canvas, centre, thickness + 1, colour, -1, cv2.LINE_AA)
    return canvas


def _caption(canvas: np.ndarray, text: str) -> None:
    scale = max(0.4, min(canvas.shape[:2]) / 720)
    origin = (8, int(24 * scale) + 4)
    cv2.putText(canvas, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)


def write_overlay(
    frames: Iterable[Frame],
    result: CaptureResult | Take,
    path: Path,
    should_cancel: ShouldCancel = never_cancel,
    files: StagedFiles | None = None,
) -> Path:
    """Write the preview of ``result`` over ``frames`` (the same source and range the capture read) to ``path``.

    Args:
        frames: the source's frames; those whose index is not in ``result.frame_index`` are passed over.
        result: the capture: one hand, or a take of one or two.
        path: ``.mp4``, ``.m4v``, ``.mov``, ``.mkv`` or ``.avi``.
        should_cancel: checked between frames; when it returns ``True`` nothing is left at ``path``.
        files: a set of staged files to join (``atomic.StagedFiles``): the video is then renamed over ``path`` when
            the set's owner commits it, with the files written beside it.

    Returns:
        ``path``, holding exactly ``result.num_frames`` frames.

    Raises:
        OverlayError: an unsupported suffix, a missing folder, a video OpenCV cannot write there, or one that does not
            play back whole once written (a full disk); ``path`` is then left as it was.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in CODECS:
        raise OverlayError(f"{path}: preview videos are {', '.join(CODECS)}")
    if not path.parent.is_dir():
        raise OverlayError(f"{path}: folder {path.parent} does not exist")
    width, height = result.image_size
    try:
        with joining(files) as staged:
            temporary = staged.stage(path)
            writer = cv2.VideoWriter(
                str(temporary), cv2.VideoWriter_fourcc(*CODECS[suffix]), result.fps, (width, height)
            )
            try:
                if not writer.isOpened():
                    raise OverlayError(f"{path}: OpenCV cannot write {suffix} video here{_free_space(path)}")
                written = _write_frames(writer, frames, result, path, should_cancel)
            finally:
                writer.release()
            if written != result.num_frames:
                raise OverlayError(f"{path}: the source gave {written} of the capture's {result.num_frames} frames")
            if not _plays_back(temporary, written):
                raise OverlayError(f"{path}: the written video does not play back whole{_free_space(path)}")
    except OSError as error:
        raise OverlayError(f"{path}: could not write ({error.strerror or error})") from None
    log.debug("wrote %s (%d frames)", path, written)
    return path


def _plays_back(path: Path, frames: int) -> bool:
    """Whether the video at ``path`` opens, states ``frames`` frames and decodes its last one (a write cut short by
    a full disk loses the index at the end of an .mp4 or .avi, and the last frames of an .mkv)."""
    capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    try:
        if not capture.isOpened() or round(capture.get(cv2.CAP_PROP_FRAME_COUNT)) != frames:
            return False
        capture.set(cv2.CAP_PROP_POS_FRAMES, frames - 1)
        return bool(capture.read()[0])
    finally:
        capture.release()


def _free_space(path: Path) -> str:
    """``" (its disk is full)"`` when the folder of ``path`` has under a megabyte free, else ``""``."""
    try:
        full = shutil.disk_usage(path.parent).free < 1 << 20
    except OSError:
        full = False
    return " (its disk is full)" if full else ""


def _write_frames(
    writer: cv2.VideoWriter,
    frames: Iterable[Frame],
    result: CaptureResult | Take,
    path: Path,
    should_cancel: ShouldCancel,
) -> int:
    """Draw and write each frame of the capture; returns how many were written."""
    take = result if isinstance(result, Take) else Take((result,))
    width, height = result.image_size
    frame_index = result.frame_index  # increasing: each frame's entry is found by bisection
    written = 0
    for frame in frames:
        entry = int(np.searchsorted(frame_index, frame.index))
        if entry == len(frame_index) or frame_index[entry] != frame.index:
            continue
        if should_cancel():
            raise CaptureCancelledError(f"{path}: cancelled")
        if frame.image is None:
            canvas = np.zeros((height, width, 3), dtype=np.uint8)
            _caption(canvas, f"frame {frame.index}: unreadable")
        elif len(take) == 1:
            hand = take.hands[0]
            canvas = draw_skeleton(frame.image, hand.joints_uv[entry], hand.confidence[entry])
            _caption(canvas, f"frame {frame.index}  confidence {hand.confidence[entry].mean():.2f}")
        else:
            canvas, notes = frame.image, []
            for hand in take:
                if hand.presence[entry]:
                    canvas = draw_skeleton(canvas, hand.joints_uv[entry], hand.confidence[entry])
                    notes.append(f"{hand.hand} {hand.confidence[entry].mean():.2f}")
                else:
                    notes.append(f"{hand.hand} absent")
            _caption(canvas, f"frame {frame.index}  " + "  ".join(notes))
        writer.write(cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR))
        written += 1
        if written % BLOCK_FRAMES == 0:  # a capture's arrays on disk stay resident a block of frames at a time
            release(*(values for hand in take for values in (hand.joints_uv, hand.confidence)))
    return written
