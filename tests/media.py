"""Real media files for the capture tests, written with OpenCV: videos and image folders of synthetic frames."""

from __future__ import annotations

import functools
import struct
from pathlib import Path

import cv2
import numpy as np

from addon.core.assets import DEFAULT_PRECISION, DETNET_PRECISIONS, asset_path
from addon.inference.pipeline import CaptureModels, CaptureSettings


def synthetic_frames(count: int, size: tuple[int, int] = (160, 120), seed: int = 0) -> list[np.ndarray]:
    """``count`` RGB uint8 frames of a skin-coloured blob with fingers moving over a textured background."""
    width, height = size
    rng = np.random.default_rng(seed)
    background = cv2.GaussianBlur(rng.integers(0, 255, (height, width, 3), dtype=np.uint8), (0, 0), 3)
    frames = []
    for index in range(count):
        image = background.copy()
        centre = (int(width * (0.3 + 0.4 * index / max(count - 1, 1))), height // 2)
        radius = max(4, min(width, height) // 6)
        cv2.circle(image, centre, radius, (220, 170, 130), -1)
        for finger in range(5):
            angle = np.radians(-150 + 30 * finger + 5 * index)
            tip = (int(centre[0] + 2 * radius * np.cos(angle)), int(centre[1] + 2 * radius * np.sin(angle)))
            cv2.line(image, centre, tip, (210, 160, 120), max(2, radius // 3))
        frames.append(image)
    return frames


def write_video(path: Path, frames: list[np.ndarray], fps: float = 25.0, fourcc: str | None = None) -> Path:
    """Encode RGB frames; the codec follows the suffix (mp4v for .mp4, MJPG for .avi) unless given."""
    fourcc = fourcc or {".avi": "MJPG"}.get(path.suffix, "mp4v")
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (width, height))
    assert writer.isOpened(), f"OpenCV cannot write {path}"
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def write_variable_rate_video(path: Path, frames: list[np.ndarray], times: list[float]) -> Path:
    """An ``.mp4`` whose frames are shown at ``times`` (seconds, increasing, from 0), as a phone records at a
    variable rate: OpenCV writes it at the average rate and its time-to-sample table (``stts``) is rewritten.

    The last frame lasts until the video's original end (``len(frames) / average``), so ``times[-1]`` must come
    before that; the boxes around the table (``moov`` … ``stbl``) grow with it (OpenCV puts ``moov`` after the
    frames' data, so no data offset moves).
    """
    duration = len(frames) * (times[-1] - times[0]) / (len(frames) - 1)
    write_video(path, frames, fps=len(frames) / duration)
    data = bytearray(path.read_bytes())
    *_, mdhd = _box_path(data, (b"moov", b"trak", b"mdia", b"mdhd"))
    timescale, length = struct.unpack(">II", data[mdhd + 20 : mdhd + 28])
    ticks = np.round(np.asarray(times) * timescale).astype(np.int64)
    assert np.all(np.diff(ticks) > 0) and ticks[-1] < length
    deltas = np.diff(ticks, append=length)
    *parents, stts = _box_path(data, (b"moov", b"trak", b"mdia", b"minf", b"stbl", b"stts"))
    body = struct.pack(">II", 0, len(deltas)) + b"".join(struct.pack(">II", 1, int(delta)) for delta in deltas)
    box = struct.pack(">I4s", 8 + len(body), b"stts") + body
    old_size = struct.unpack(">I", data[stts : stts + 4])[0]
    for parent in parents:
        struct.pack_into(">I", data, parent, struct.unpack(">I", data[parent : parent + 4])[0] + len(box) - old_size)
    data[stts : stts + old_size] = box
    path.write_bytes(bytes(data))
    return path


def _box_path(data: bytearray, kinds: tuple[bytes, ...]) -> list[int]:
    """Offsets of the nested MP4 boxes ``kinds`` (outermost first) in ``data``."""
    offsets, start, end = [], 0, len(data)
    for kind in kinds:
        while start + 8 <= end and data[start + 4 : start + 8] != kind:
            start += struct.unpack(">I", data[start : start + 4])[0]
        assert start + 8 <= end, f"no {kind} box"
        offsets.append(start)
        start, end = start + 8, start + struct.unpack(">I", data[start : start + 4])[0]
    return offsets


def write_image_folder(folder: Path, frames: list[np.ndarray], pattern: str = "frame{:d}.png") -> Path:
    """Write RGB frames as numbered images (``pattern`` formats the 0-based index)."""
    folder.mkdir(parents=True, exist_ok=True)
    for index, frame in enumerate(frames):
        assert cv2.imwrite(str(folder / pattern.format(index)), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    return folder


def count_video_frames(path: Path) -> int:
    """Frames OpenCV decodes from ``path`` (reading them all)."""
    capture = cv2.VideoCapture(str(path))
    count = 0
    while capture.read()[0]:
        count += 1
    capture.release()
    return count


@functools.cache
def shipped_models(precision: str = DEFAULT_PRECISION) -> CaptureModels:
    """The bundled DetNet of ``precision``, IKNet and hand model, loaded once per test session (2 CPU threads)."""
    assert asset_path(DETNET_PRECISIONS[precision]).is_file() and asset_path("models/iknet.onnx").is_file()
    return CaptureModels.load(CaptureSettings(input=Path("."), threads=2, precision=precision))
