import types
from pathlib import Path

import cv2
import numpy as np
import pytest

from addon.inference.frame_source import (
    DEFAULT_FPS,
    FrameRange,
    FrameSourceError,
    natural_key,
    open_frame_source,
)
from addon.inference.report import CaptureCancelledError
from tests.media import write_image_folder, write_variable_rate_video, write_video


def flat_frames(count, size=(96, 64)):
    """Frame i is a flat grey of level 20·i with a pure red square in the top-left corner."""
    width, height = size
    frames = []
    for index in range(count):
        frame = np.full((height, width, 3), 20 * index, dtype=np.uint8)
        frame[:16, :16] = (255, 0, 0)
        frames.append(frame)
    return frames


@pytest.mark.parametrize("suffix", [".mp4", ".avi"])
def test_video_streams_rgb_frames_with_the_file_fps(tmp_path, suffix):
    path = write_video(tmp_path / f"clip{suffix}", flat_frames(10), fps=24.0)
    source = open_frame_source(path)
    assert (source.fps, source.image_size, source.frame_count, source.selected_count) == (24.0, (96, 64), 10, 10)
    stream = source.frames()
    assert isinstance(stream, types.GeneratorType)
    frames = list(stream)
    assert [f.index for f in frames] == list(range(10))
    for frame in frames:
        assert frame.image.shape == (64, 96, 3) and frame.image.dtype == np.uint8
        red = frame.image[4:12, 4:12].reshape(-1, 3).mean(axis=0)
        assert red[0] > 200 and red[1] < 50 and red[2] < 50  # RGB order, not BGR
        assert abs(frame.image[40:, 40:].mean() - 20 * frame.index) < 6  # lossy codec, right frame


def test_video_range_step_and_fps_override(tmp_path):
    path = write_video(tmp_path / "clip.avi", flat_frames(12))
    source = open_frame_source(path, FrameRange(start=2, end=10, step=3), fps=50.0)
    frames = list(source.frames())
    assert [f.index for f in frames] == [2, 5, 8] and source.selected_count == 3 and source.fps == 50.0
    assert [round(f.image[40:, 40:].mean() / 20) for f in frames] == [2, 5, 8]
    past_the_end = open_frame_source(path, FrameRange(start=9, end=40, step=2))
    assert [f.index for f in past_the_end.frames()] == [9, 11]


def test_passing_over_frames_before_a_late_start_can_be_cancelled(tmp_path):
    path = write_video(tmp_path / "long.avi", flat_frames(60))
    checks = []

    def cancel_on_the_second_check():
        checks.append(True)
        return len(checks) >= 2

    with pytest.raises(CaptureCancelledError, match=r"long\.avi: capture cancelled"):
        next(open_frame_source(path, FrameRange(start=50)).frames(cancel_on_the_second_check))
    assert len(checks) == 2  # checked while frames 0 … 49 were passed over, before any was yielded
    assert next(open_frame_source(path, FrameRange(start=50)).frames()).index == 50


def test_image_folder_natural_order_and_pixel_formats(tmp_path):
    folder = tmp_path / "shots"
    folder.mkdir()
    base = np.zeros((32, 48, 3), dtype=np.uint8)
    grey = np.full((32, 48), 77, dtype=np.uint8)
    rgba = np.zeros((32, 48, 4), dtype=np.uint8)
    rgba[..., :3] = (10, 20, 30)  # BGR as OpenCV writes it
    rgba[..., 3] = 0  # fully transparent: alpha is dropped, colour kept
    deep = np.zeros((32, 48, 3), dtype=np.uint16)
    deep[..., 0], deep[..., 1], deep[..., 2] = 257 * 200, 257 * 100, 65535  # BGR
    cv2.imwrite(str(folder / "shot10.png"), base + 10)
    cv2.imwrite(str(folder / "shot2.png"), grey)
    cv2.imwrite(str(folder / "shot1.png"), rgba)
    cv2.imwrite(str(folder / "shot3.tif"), deep)
    cv2.imwrite(str(folder / "shot4.jpg"), base + 120)
    (folder / "notes.txt").write_text("not an image")

    source = open_frame_source(folder)
    assert source.fps == DEFAULT_FPS and source.image_size == (48, 32) and source.frame_count == 5
    frames = list(source.frames())
    assert [f.name.rsplit("/", 1)[-1] for f in frames] == [
        "shot1.png",
        "shot2.png",
        "shot3.tif",
        "shot4.jpg",
        "shot10.png",
    ]
    assert all(f.image.shape == (32, 48, 3) and f.image.dtype == np.uint8 for f in frames)
    assert tuple(frames[0].image[0, 0]) == (30, 20, 10)  # RGBA → RGB
    assert tuple(frames[1].image[0, 0]) == (77, 77, 77)  # grey → RGB
    assert tuple(frames[2].image[0, 0]) == (255, 100, 200)  # 16-bit → 8-bit RGB
    assert abs(int(frames[3].image[0, 0, 0]) - 120) <= 2
    assert tuple(frames[4].image[0, 0]) == (10, 10, 10)

    ranged = open_frame_source(folder, FrameRange(start=1, step=2), fps=12.0)
    assert [f.index for f in ranged.frames()] == [1, 3] and ranged.fps == 12.0


def test_single_image_file(tmp_path):
    folder = write_image_folder(tmp_path / "one", flat_frames(1))
    source = open_frame_source(folder / "frame0.png")
    frames = list(source.frames())
    assert len(frames) == 1 and frames[0].image[0, 0, 0] == 255


def test_natural_key_orders_numbers_by_value():
    names = ["f10.png", "f2.png", "F1.png", "f1a.png", "g0.png", "f02b.png"]
    assert sorted(names, key=natural_key) == ["F1.png", "f1a.png", "f2.png", "f02b.png", "f10.png", "g0.png"]


def test_hidden_files_in_an_image_folder_are_not_frames(tmp_path):
    folder = write_image_folder(tmp_path / "copied", flat_frames(3))
    (folder / "._frame0.png").write_bytes(b"\x00\x05\x16\x07 macOS resource fork")
    (folder / ".frame9.png").write_bytes((folder / "frame1.png").read_bytes())
    source = open_frame_source(folder)
    assert [Path(frame.name).name for frame in source.frames()] == ["frame0.png", "frame1.png", "frame2.png"]


def test_images_that_differ_only_in_their_suffix_are_warned_of(tmp_path):
    folder = write_image_folder(tmp_path / "exported", flat_frames(2))
    write_image_folder(folder, flat_frames(1), pattern="frame{:d}.jpg")  # frame0 exported twice
    warnings = []
    source = open_frame_source(folder, report=lambda level, message: warnings.append((level, message)))
    assert len(list(source.frames())) == 3
    assert warnings == [("WARNING", f"{folder}: frame0.jpg and frame0.png share a name; each is read as a frame")]


def test_a_range_that_selects_nothing_is_an_error(tmp_path):
    folder = write_image_folder(tmp_path / "few", flat_frames(3))
    with pytest.raises(FrameSourceError, match="few: the frame range selects none of its 3 images"):
        open_frame_source(folder, FrameRange(start=5))
    with pytest.raises(FrameSourceError, match="need 0 ≤ start < end"):
        FrameRange(start=4, end=2)


def test_a_variable_rate_video_is_timed_by_its_timestamps(tmp_path):
    # 16 frames at 15 fps, then 8 at 60 fps: 19 fps on average, which would put frame 16 at 0.83 s, not 1.08 s.
    times = [index / 15 for index in range(16)] + [16 / 15 + index / 60 for index in range(1, 9)]
    path = write_variable_rate_video(tmp_path / "phone.mp4", flat_frames(24), times)
    warnings = []
    source = open_frame_source(path, report=lambda level, message: warnings.append(message))
    indices = np.array([frame.index for frame in source.frames()])
    assert indices.tolist() == list(range(24)) and abs(source.fps - 24 / (24 * times[-1] / 23)) < 1e-3
    assert np.allclose(source.frame_times(indices), times, atol=1e-3)
    assert np.allclose(source.frame_times(np.array([0, 30])), [0.0, times[-1] + 7 / source.fps], atol=1e-3)
    rate = "frames 17–83 ms apart, 19.2 fps on average"
    assert warnings[0] == f"{path}: variable frame rate ({rate}); keyed at its timestamps"
    assert open_frame_source(path, fps=25.0).frame_times(indices) is None  # the user's rate wins


def test_a_constant_rate_video_keeps_index_over_fps(tmp_path):
    source = open_frame_source(write_video(tmp_path / "steady.mp4", flat_frames(12), fps=24.0))
    indices = np.array([frame.index for frame in source.frames()])
    assert len(source.stamps) == 12 and source.frame_times(indices) is None
