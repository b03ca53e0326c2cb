"""End-to-end captures on real files with the shipped (possibly untrained) models: shapes, files, mirroring,
cancellation. Nothing here depends on DetNet's accuracy."""

import logging

import numpy as np
import pytest

from addon import cli
from addon.core import frame_blocks, rotations
from addon.core.assets import SAMPLE_CLIP, asset_path
from addon.core.capture_result import CaptureResult
from addon.core.skeleton import JOINT_NAMES
from addon.inference.frame_source import FrameRange, open_frame_source
from addon.inference.pipeline import CaptureSettings, run_capture
from addon.inference.report import CaptureCancelledError
from tests.media import count_video_frames, shipped_models, synthetic_frames, write_image_folder, write_video

DESIGN_SHAPES = {
    "joints_uv": (8, 21, 2),
    "joints_xyz": (8, 21, 3),
    "quat_global": (8, 21, 4),
    "beta": (10,),
    "confidence": (8, 21),
    "frame_index": (8,),
    "fps": (),
    "image_size": (2,),
    "hand": (),
    "root_cam": (8, 3),
    "joint_names": (21,),
    "focal": (),
    "source": (),
}
"""DESIGN.md's CaptureResult fields, plus the camera's focal length and the footage's name."""


def capture(source, **options):
    settings = CaptureSettings(input=source, threads=2, **options)
    messages = []
    models = shipped_models(settings.precision)
    result = run_capture(settings, report=lambda level, text: messages.append((level, text)), models=models)
    return result, messages


def test_cli_capture_writes_every_design_array_and_a_matching_overlay(tmp_path, caplog):
    caplog.set_level(logging.INFO)
    video = write_video(tmp_path / "take.mp4", synthetic_frames(8), fps=25.0)
    out, overlay = tmp_path / "take.npz", tmp_path / "preview.mp4"
    assert cli.main(["capture", str(video), "-o", str(out), "--overlay", str(overlay), "--threads", "2"]) == 0
    assert "captured 8 frames (right hand)" in caplog.text
    with np.load(out, allow_pickle=False) as data:
        assert {name: data[name].shape for name in data.files} == DESIGN_SHAPES
        assert data["frame_index"].tolist() == list(range(8)) and float(data["fps"]) == 25.0
        assert data["image_size"].tolist() == [160, 120] and str(data["hand"]) == "right"
        assert tuple(data["joint_names"]) == JOINT_NAMES
        assert float(data["focal"]) == pytest.approx(0.5 * 160 / np.tan(np.radians(30.0)))
        assert str(data["source"]) == str(video)
        quat = data["quat_global"]
        assert np.allclose(np.linalg.norm(quat, axis=-1), 1.0, atol=1e-9)
        assert np.all(np.sum(quat[1:] * quat[:-1], axis=-1) >= 0.0)  # continuous in time
        assert np.all(np.isfinite(data["root_cam"])) and np.all(data["confidence"] > 0.0)
    assert count_video_frames(overlay) == 8
    assert sorted(p.name for p in tmp_path.iterdir()) == ["preview.mp4", "take.mp4", "take.npz"]


def test_left_hand_capture_of_a_mirrored_clip_is_the_mirrored_right_hand_capture(tmp_path):
    # Whole frames of the sample (400 px wide), so both captures read the same hand through the same path. DetNet's
    # crop is resampled (224 px, turned upright), and OpenCV's warp rounds coordinates to 1/32 px, which mirroring
    # does not commute with: measured 0.05 px median and 3.2 px at the 95th percentile between the two, one
    # fingertip of 126 joints read on the other finger (76 px); a mirror done wrong would move every joint by the
    # hand's width. The float DetNet: the int8 one turns that rounding into 2.3 px median, 15 px at the 95th
    # percentile (its joints are less smooth in the input), which would hide what this test looks for.
    frames = [frame.image for frame in open_frame_source(asset_path(SAMPLE_CLIP), FrameRange(step=15)).frames()]
    original = write_image_folder(tmp_path / "original", frames)
    mirrored = write_image_folder(tmp_path / "mirrored", [np.ascontiguousarray(f[:, ::-1]) for f in frames])
    right, _ = capture(original, hand="right", crop="full", precision="fp32")
    left, _ = capture(mirrored, hand="left", crop="full", precision="fp32")
    assert left.hand == "left" and right.hand == "right"
    flip = np.array([-1.0, 1.0, 1.0])
    unmirrored_uv = np.stack([frames[0].shape[1] - 1 - left.joints_uv[..., 0], left.joints_uv[..., 1]], axis=-1)
    difference_px = np.linalg.norm(unmirrored_uv - right.joints_uv, axis=-1)
    assert np.median(difference_px) < 0.5 and np.percentile(difference_px, 95) < 6.0
    # Per joint, at the 95th percentile: measured 0.010 (xyz) and 0.044 (quaternions); a mirror that forgot to flip
    # x reads 0.69 and 1.86.
    xyz_distance = np.linalg.norm(left.joints_xyz - right.joints_xyz * flip, axis=-1)
    quat_distance = np.linalg.norm(left.quat_global - rotations.mirror_x(right.quat_global), axis=-1)
    assert np.percentile(xyz_distance, 95) < 0.02 and np.percentile(quat_distance, 95) < 0.1
    assert np.abs(left.root_cam - right.root_cam * flip).max() < 2e-3
    assert np.abs(left.beta - right.beta).max() < 0.01 and np.abs(left.confidence - right.confidence).max() < 0.01


def test_auto_hand_picks_a_view_and_equals_that_explicit_capture(tmp_path):
    folder = write_image_folder(tmp_path / "clip", synthetic_frames(5, size=(128, 96), seed=2))
    auto, messages = capture(folder, hand="auto", crop="full")
    assert messages[0][0] == "INFO" and f"hand auto: {auto.hand}" in messages[0][1]
    # Synthetic frames hold no real hand: DetNet may say so of some of them, and nothing else.
    assert all(level == "WARNING" and "no hand found" in text for level, text in messages[1:]), messages
    explicit, _ = capture(folder, hand=auto.hand, crop="full")
    assert np.array_equal(auto.quat_global, explicit.quat_global)
    assert np.array_equal(auto.joints_uv, explicit.joints_uv)


def test_tracking_from_a_user_box_and_the_frame_range(tmp_path):
    video = write_video(tmp_path / "take.avi", synthetic_frames(9, size=(200, 150)), fps=30.0)
    result, messages = capture(video, box=(40, 40, 90, 70), frame_range=FrameRange(1, 9, 2))
    assert result.frame_index.tolist() == [1, 3, 5, 7] and result.fps == 30.0
    assert all("no hand found" in text for _, text in messages), messages  # synthetic frames hold no real hand
    assert np.allclose(result.times, [1 / 30, 3 / 30, 5 / 30, 7 / 30])


def test_smoothing_reduces_frame_to_frame_jitter(tmp_path):
    folder = write_image_folder(tmp_path / "clip", synthetic_frames(8, size=(128, 96), seed=3))
    raw, _ = capture(folder, crop="full", smooth=0.0)
    smooth, _ = capture(folder, crop="full", smooth=1.0)
    for name in ("joints_uv", "joints_xyz", "quat_global"):
        jitter_raw = np.abs(np.diff(getattr(raw, name), axis=0)).mean()
        assert np.abs(np.diff(getattr(smooth, name), axis=0)).mean() < 0.8 * jitter_raw, name
    assert np.array_equal(raw.confidence, smooth.confidence) and np.array_equal(raw.beta, smooth.beta)


@pytest.mark.parametrize("cancel_after", [2, 8], ids=["while-detecting", "while-writing-the-overlay"])
def test_cancellation_leaves_no_output(tmp_path, cancel_after):
    folder = write_image_folder(tmp_path / "clip", synthetic_frames(5, size=(128, 96)))
    out, overlay = tmp_path / "take.npz", tmp_path / "preview.mp4"
    calls = []

    def should_cancel():
        calls.append(1)
        return len(calls) > cancel_after

    settings = CaptureSettings(input=folder, output=out, overlay=overlay, crop="full", threads=2)
    with pytest.raises(CaptureCancelledError, match="cancelled"):
        run_capture(settings, should_cancel=should_cancel, models=shipped_models())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip"]
    run_capture(settings, models=shipped_models())  # the same settings, not cancelled
    assert CaptureResult.load(out).num_frames == 5 and count_video_frames(overlay) == 5


def test_a_capture_run_a_few_frames_at_a_time_equals_one_run_whole(monkeypatch):
    # The sequence stages work a block of frames at a time so that a long capture's memory does not grow with
    # them; the sample's 90 frames in blocks of 7 must give what one block gives.
    source = asset_path(SAMPLE_CLIP)
    whole, _ = capture(source)
    monkeypatch.setattr(frame_blocks, "BLOCK_FRAMES", 7)
    chunked, _ = capture(source)
    assert np.array_equal(chunked.joints_uv, whole.joints_uv) and np.array_equal(chunked.beta, whole.beta)
    assert np.allclose(chunked.quat_global, whole.quat_global, rtol=0.0, atol=1e-6)
    assert np.allclose(chunked.root_cam, whole.root_cam, rtol=0.0, atol=1e-9)
