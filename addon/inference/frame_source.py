"""Frames from a video file or an image folder, streamed one at a time as RGB uint8.

- Videos: whatever OpenCV's FFmpeg backend decodes (mp4, mov, avi, mkv, webm where the codec exists);
  fps from the container unless given; each decoded frame's timestamp is kept, and a video whose timestamps
  depart from a constant rate is timed by them (``frame_times(indices)``, with a warning).
- Image folders (or a single image): png, jpg/jpeg, tif/tiff; 8- or 16-bit (16-bit is scaled to 8-bit),
  grey, RGB or RGBA (alpha dropped); numbered names in natural order (``frame2`` before ``frame10``); hidden
  files (``.name``, such as the ``._frame0001.png`` that macOS leaves on other drives) are not frames.
  Without an fps, a folder plays at ``DEFAULT_FPS``.

Frames are numbered 0, 1, … in the source's order (a folder's sorted files); a ``FrameRange`` picks
``start ≤ index < end`` every ``step`` frames. Nothing holds more than one decoded frame.

A frame that cannot be read (a corrupt image in a folder, an undecodable frame inside a video that goes
on afterwards) is yielded as a ``Frame`` without an image and with the reason, so that the capture keeps
its place in time; problems that stop the whole source raise ``FrameSourceError`` naming the file.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..core.errors import HandMocapError
from .frame_times import describe_rate, variable_frame_times
from .image_header import MAX_PIXELS, declared_size
from .report import CaptureCancelledError, Report, ShouldCancel, log_report, never_cancel

IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
VIDEO_SUFFIXES: tuple[str, ...] = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv")

DEFAULT_FPS = 30.0
"""Frame rate of an image folder, or of a video whose container states none, unless the user gives one."""

MIN_SIDE = 32
"""Smallest frame side accepted, pixels: DetNet reads a hand from a 128 × 128 crop, and in frames much smaller than
that (a 1 × 1 frame, say) there is no hand to read, only noise that places the wrist anywhere, even behind the
camera."""

SKIPPED_PER_CANCEL_CHECK = 16
"""How many passed-over video frames (grabbed, not decoded: a few ms each at 720p) go between two cancel checks."""

MAX_UNREADABLE_RUN = 8
"""A video that fails this many consecutive reads is taken to have ended (a truncated file)."""


class FrameSourceError(HandMocapError, ValueError):
    """The input cannot be read as frames; the message names the file and the problem."""


@dataclass(frozen=True)
class FrameRange:
    """Which frames to use: ``start ≤ index < end`` (``end=None``: to the last), every ``step``-th."""

    start: int = 0
    end: int | None = None
    step: int = 1

    def __post_init__(self) -> None:
        if self.start < 0 or self.step < 1 or (self.end is not None and self.end <= self.start):
            raise FrameSourceError(
                f"frame range start={self.start}, end={self.end}, step={self.step}: need 0 ≤ start < end, step ≥ 1"
            )

    def selects(self, index: int) -> bool:
        return index >= self.start and (self.end is None or index < self.end) and (index - self.start) % self.step == 0

    def count(self, available: int) -> int:
        """How many frames of a source with ``available`` frames are selected."""
        stop = available if self.end is None else min(available, self.end)
        return max(0, -(-(stop - self.start) // self.step))


@dataclass(frozen=True)
class Frame:
    """One frame: its index in the source and its ``(H, W, 3)`` RGB uint8 image, or ``None`` with the reason."""

    index: int
    image: np.ndarray | None
    name: str
    problem: str = ""


def to_rgb8(image: np.ndarray, name: str) -> np.ndarray:
    """An image as OpenCV reads it (``IMREAD_UNCHANGED``: grey, BGR or BGRA; 8- or 16-bit) → ``(H, W, 3)`` RGB uint8.

    Raises:
        FrameSourceError: other depths (e.g. 32-bit float TIFF) or channel counts.
    """
    if image.dtype == np.uint16:
        image = ((image.astype(np.uint32) + 128) // 257).astype(np.uint8)
    elif image.dtype != np.uint8:
        bits = image.dtype.itemsize * 8
        kind = "float" if image.dtype.kind == "f" else "integer"
        raise FrameSourceError(f"{name}: {bits}-bit {kind} images are not supported (8- or 16-bit only)")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    raise FrameSourceError(f"{name}: images with shape {image.shape} are not supported (grey, RGB or RGBA only)")


def _check_size(width: int, height: int, name: str) -> None:
    if width <= 0 or height <= 0:
        raise FrameSourceError(f"{name}: frames have no size ({width} x {height})")
    if min(width, height) < MIN_SIDE:
        raise FrameSourceError(
            f"{name}: {width} x {height} frames are under the {MIN_SIDE}-pixel minimum side; no hand can be read there"
        )
    if width * height > MAX_PIXELS:
        raise FrameSourceError(
            f"{name}: {width} x {height} frames exceed the {MAX_PIXELS / 1e6:.0f}-megapixel limit; "
            "scale the footage down"
        )


def natural_key(name: str) -> tuple:
    """Sort key putting ``frame2`` before ``frame10``: digit runs compare as numbers."""
    return tuple((0, int(part), "") if part.isdigit() else (1, 0, part.lower()) for part in re.split(r"(\d+)", name))


def is_hidden(path: Path) -> bool:
    """Whether ``path``'s name starts with a dot (a hidden file, or macOS's ``._`` metadata beside a copied file)."""
    return path.name.startswith(".")


def folder_images(folder: Path) -> list[Path]:
    """The image files directly in ``folder`` (``IMAGE_SUFFIXES``, hidden files left out), in natural order."""
    images = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and not is_hidden(p) and p.is_file()]
    return sorted(images, key=lambda p: natural_key(p.name))


class FrameSource:
    """Base of the sources: the file's name, fps, frame size, and a stream of ``Frame``.

    Attributes:
        path: the input file or folder.
        fps: frames per second (the file's, the user's, or ``DEFAULT_FPS``).
        image_size: ``(width, height)`` of every frame, pixels.
        frame_count: frames the source holds before the range is applied (a video's header may be wrong).
        frame_range: the frames to yield.
    """

    path: Path
    fps: float
    image_size: tuple[int, int]
    frame_count: int
    frame_range: FrameRange

    @property
    def selected_count(self) -> int:
        """Frames the range selects, as far as the source's header knows."""
        return self.frame_range.count(self.frame_count)

    def frame_times(self, indices: np.ndarray) -> np.ndarray | None:
        """``(T,)`` seconds of the frames ``indices`` where they are not ``index / fps`` (a variable-rate video,
        after ``frames()`` has gone over them), else ``None``."""
        return None

    def frames(self, should_cancel: ShouldCancel = never_cancel) -> Iterator[Frame]:
        """Yield the selected frames in order, decoding one at a time.

        ``should_cancel`` is also checked while frames before and between the selected ones are passed over (a
        late start in a long video takes many of them); ``True`` raises ``CaptureCancelledError``.
        """
        raise NotImplementedError

    def _check_cancel(self, should_cancel: ShouldCancel) -> None:
        if should_cancel():
            raise CaptureCancelledError(f"{self.path}: capture cancelled")


class ImageSequenceSource(FrameSource):
    """A folder of images (or one image file), sorted naturally by name."""

    def __init__(self, path: Path, frame_range: FrameRange, fps: float | None, report: Report = log_report) -> None:
        self.path = path
        self.frame_range = frame_range
        if path.is_dir():
            self.files = folder_images(path)
            if not self.files:
                suffixes = ", ".join(IMAGE_SUFFIXES)
                raise FrameSourceError(f"{path}: folder holds no images ({suffixes})")
            _report_shared_names(path, self.files, report)
        else:
            self.files = [path]
        self.frame_count = len(self.files)
        self.fps = fps or DEFAULT_FPS
        selected = [i for i in range(self.frame_count) if frame_range.selects(i)]
        if not selected:
            raise FrameSourceError(f"{path}: the frame range selects none of its {self.frame_count} images")
        # The first image that decodes sets the frame size; unreadable ones before it are skipped as in the middle.
        first = next((image for image in map(self._read, (self.files[i] for i in selected)) if image is not None), None)
        if first is None and len(selected) == 1:
            raise FrameSourceError(f"{self.files[selected[0]]}: not a readable image")
        if first is None:
            raise FrameSourceError(f"{path}: none of the {len(selected)} images the range selects is readable")
        height, width = first.shape[:2]
        self.image_size = (width, height)

    def _read(self, file: Path) -> np.ndarray | None:
        """``(H, W, 3)`` RGB uint8, or ``None`` when the file does not decode; unsupported formats and frames over
        ``MAX_PIXELS`` raise, the size read from the file's header before anything is decoded."""
        with open(file, "rb") as stream:
            size = declared_size(stream)
            if size is not None:
                _check_size(*size, str(file))
            stream.seek(0)
            data = np.frombuffer(stream.read(), dtype=np.uint8)
        try:
            image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        except cv2.error as error:  # OPENCV_IO_MAX_IMAGE_PIXELS held a format whose header is not read here
            if "CV_IO_MAX_IMAGE_PIXELS" in str(error):
                raise FrameSourceError(
                    f"{file}: its frame exceeds the {MAX_PIXELS / 1e6:.0f}-megapixel limit"
                ) from None
            return None
        if image is None:
            return None
        _check_size(image.shape[1], image.shape[0], str(file))
        return to_rgb8(image, str(file))

    def frames(self, should_cancel: ShouldCancel = never_cancel) -> Iterator[Frame]:
        for index, file in enumerate(self.files):
            if not self.frame_range.selects(index):
                continue
            self._check_cancel(should_cancel)
            image = self._read(file)
            if image is None:
                yield Frame(index, None, str(file), f"{file}: not a readable image")
            elif (image.shape[1], image.shape[0]) != self.image_size:
                size = f"{image.shape[1]} x {image.shape[0]}"
                expected = f"{self.image_size[0]} x {self.image_size[1]}"
                yield Frame(index, None, str(file), f"{file}: {size} differs from the sequence's {expected}")
            else:
                yield Frame(index, image, str(file))


def _report_shared_names(folder: Path, files: list[Path], report: Report) -> None:
    """Warn once when images differ only in their suffix (``f0.png`` and ``f0.jpg``): each is a frame of its own."""
    seen: dict[str, Path] = {}
    for file in files:
        earlier = seen.setdefault(file.stem.lower(), file)
        if earlier != file:
            report("WARNING", f"{folder}: {earlier.name} and {file.name} share a name; each is read as a frame")
            return


class VideoSource(FrameSource):
    """A video file decoded by OpenCV (FFmpeg backend).

    Frames outside the range are grabbed and dropped rather than sought past: seeking by frame number is
    inexact for many codecs, and ``frame_index`` must be the true frame number.
    """

    def __init__(self, path: Path, frame_range: FrameRange, fps: float | None, report: Report) -> None:
        self.path = path
        self.frame_range = frame_range
        self.report = report
        self.stated_fps = fps is None
        self.stamps: dict[int, float] = {}
        """Seconds from the container of each selected frame ``frames()`` decoded, by index."""
        capture = self._open()
        try:
            width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
            height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
            _check_size(width, height, str(path))
            self.image_size = (width, height)
            self.frame_count = max(0, int(capture.get(cv2.CAP_PROP_FRAME_COUNT)))
            stated_fps = capture.get(cv2.CAP_PROP_FPS)
            ok, _ = capture.read()
            if not ok:
                raise FrameSourceError(f"{path}: no frame decodes (truncated file or unsupported codec)")
        finally:
            capture.release()
        if fps:
            self.fps = fps
        elif np.isfinite(stated_fps) and 0.0 < stated_fps <= 1000.0:
            self.fps = float(stated_fps)
        else:
            report("WARNING", f"{path}: the file states no frame rate; using {DEFAULT_FPS:g} fps (set --fps)")
            self.fps = DEFAULT_FPS

    def frame_times(self, indices: np.ndarray) -> np.ndarray | None:
        """The container's times of ``indices`` where they vary from the stated rate (``variable_frame_times``), with a
        warning; ``None`` for constant-rate footage or when the user gave the fps."""
        times = variable_frame_times(indices, self.stamps, self.fps) if self.stated_fps else None
        if times is not None and len(times) > 1:
            self.report(
                "WARNING", f"{self.path}: variable frame rate ({describe_rate(times)}); keyed at its timestamps"
            )
        return times

    def _open(self) -> cv2.VideoCapture:
        capture = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not capture.isOpened():
            capture.release()
            raise FrameSourceError(f"{self.path}: not a readable video or image (unsupported format or truncated file)")
        return capture

    def frames(self, should_cancel: ShouldCancel = never_cancel) -> Iterator[Frame]:
        capture = self._open()
        name = str(self.path)
        try:
            index = 0
            failures: list[int] = []
            while self.frame_range.end is None or index < self.frame_range.end:
                wanted = self.frame_range.selects(index)
                if not wanted and index % SKIPPED_PER_CANCEL_CHECK == 0:
                    self._check_cancel(should_cancel)
                ok, image = capture.read() if wanted else (capture.grab(), None)
                if not ok:
                    failures.append(index)
                    if len(failures) >= MAX_UNREADABLE_RUN:
                        break
                    index += 1
                    continue
                # Frames that failed before one that decodes were corrupt, not the end of the file.
                for failed in failures:
                    if self.frame_range.selects(failed):
                        yield Frame(failed, None, name, f"{name}: frame {failed} does not decode")
                failures = []
                if wanted:
                    self.stamps[index] = capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                    yield Frame(index, cv2.cvtColor(image, cv2.COLOR_BGR2RGB), name)
                index += 1
            end = failures[0] if failures else index
            if failures and end < self.frame_count:
                ended = f"{name}: the video ends after {end} of its {self.frame_count} frames (truncated?)"
                self.report("WARNING", ended)
        finally:
            capture.release()


def open_frame_source(
    path: str | Path, frame_range: FrameRange | None = None, fps: float | None = None, report: Report = log_report
) -> FrameSource:
    """The source for a video file, an image file or a folder of images.

    Args:
        path: the input.
        frame_range: frames to use (all by default).
        fps: frames per second to use instead of the file's (required to be > 0 when given).
        report: receives warnings about the source as a whole (no frame rate stated, a video that ends early,
            images of a folder that differ only in their suffix).

    Raises:
        FrameSourceError: a missing path, a file that is neither video nor image, an empty folder, frames too
            large or of an unsupported depth; the message names the file.
    """
    path = Path(path)
    frame_range = frame_range or FrameRange()
    if fps is not None and not (np.isfinite(fps) and fps > 0.0):
        raise FrameSourceError(f"{path}: fps must be a positive number, got {fps}")
    if not path.exists():
        raise FrameSourceError(f"{path}: no such file or folder")
    if path.is_dir() or path.suffix.lower() in IMAGE_SUFFIXES:
        return ImageSequenceSource(path, frame_range, fps, report)
    return VideoSource(path, frame_range, fps, report)
