"""Bad input through the command line, on real files: one clear line naming the file, a non-zero exit where the
capture cannot go on, and never a partial output file."""

import logging

import cv2
import numpy as np
import onnx
import pytest

from addon import cli
from addon.core.assets import asset_path
from addon.core.capture_result import CaptureResult
from addon.inference.frame_source import MAX_PIXELS
from addon.inference.pipeline import CaptureSettings, CaptureSettingsError
from tests.media import synthetic_frames, write_image_folder, write_video


def run_cli(tmp_path, caplog, source, *options):
    """``handmocap capture SOURCE -o tmp/out.npz OPTIONS``: exit status, the log's lines, and whether out.npz exists."""
    caplog.clear()
    caplog.set_level(logging.INFO)
    out = tmp_path / "out.npz"
    status = cli.main(["capture", str(source), "-o", str(out), "--crop", "full", "--threads", "2", *options])
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert not leftovers, f"temporary files left behind: {leftovers}"
    return status, [record.getMessage() for record in caplog.records], out.exists()


def assert_refused(outcome, *fragments):
    status, lines, written = outcome
    errors = [line for line in lines if "\n" not in line and all(fragment in line for fragment in fragments)]
    assert status == 1 and not written and errors, lines


def test_missing_path(tmp_path, caplog):
    assert_refused(run_cli(tmp_path, caplog, tmp_path / "nowhere.mp4"), "nowhere.mp4: no such file or folder")


def test_a_file_that_is_not_media(tmp_path, caplog):
    (tmp_path / "notes.txt").write_text("hello")
    (tmp_path / "fake.mp4").write_bytes(b"\x00\x01 this is no video" * 100)
    assert_refused(run_cli(tmp_path, caplog, tmp_path / "notes.txt"), "notes.txt: not a readable video or image")
    assert_refused(run_cli(tmp_path, caplog, tmp_path / "fake.mp4"), "fake.mp4: not a readable video or image")
    (tmp_path / "fake.png").write_bytes(b"not a png")
    assert_refused(run_cli(tmp_path, caplog, tmp_path / "fake.png"), "fake.png: not a readable image")


def test_an_empty_folder(tmp_path, caplog):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "readme.txt").write_text("no frames here")
    assert_refused(run_cli(tmp_path, caplog, tmp_path / "empty"), "empty: folder holds no images")


def test_a_truncated_video(tmp_path, caplog):
    mp4 = write_video(tmp_path / "cut.mp4", synthetic_frames(20, size=(128, 96)))
    mp4.write_bytes(mp4.read_bytes()[: mp4.stat().st_size // 2])  # its index (moov) is at the end: unreadable
    assert_refused(run_cli(tmp_path, caplog, mp4), "cut.mp4: not a readable video or image")

    avi = write_video(tmp_path / "cut.avi", synthetic_frames(20, size=(128, 96)))
    avi.write_bytes(avi.read_bytes()[: avi.stat().st_size // 2])  # MJPG frames: the first half still decodes
    status, lines, written = run_cli(tmp_path, caplog, avi)
    assert status == 0 and written
    frames = CaptureResult.load(tmp_path / "out.npz").num_frames
    assert 3 <= frames < 20
    assert any(f"cut.avi: the video ends after {frames} of its 20 frames (truncated?)" in line for line in lines)


def test_a_corrupt_frame_in_an_image_folder_is_skipped_with_zero_confidence(tmp_path, caplog):
    folder = write_image_folder(tmp_path / "shots", synthetic_frames(6, size=(128, 96)))
    (folder / "frame3.png").write_bytes((folder / "frame3.png").read_bytes()[:40])  # header only
    status, lines, written = run_cli(tmp_path, caplog, folder)
    assert status == 0 and written
    assert any("frame3.png: not a readable image; skipped (zero confidence)" in line for line in lines)
    result = CaptureResult.load(tmp_path / "out.npz")
    assert result.frame_index.tolist() == [0, 1, 2, 3, 4, 5]
    assert np.all(result.confidence[3] == 0.0) and np.all(np.delete(result.confidence, 3, axis=0) > 0.0)
    assert np.all(np.isfinite(result.quat_global[3])) and np.all(np.isfinite(result.root_cam[3]))


def test_an_unsupported_bit_depth(tmp_path, caplog):
    folder = write_image_folder(tmp_path / "shots", synthetic_frames(4, size=(64, 48)))
    cv2.imwrite(str(folder / "frame2.tif"), np.random.default_rng(0).random((48, 64, 3), dtype=np.float32))
    (folder / "frame2.png").unlink()
    assert_refused(run_cli(tmp_path, caplog, folder), "frame2.tif: 32-bit float images are not supported")
    assert_refused(
        run_cli(tmp_path, caplog, folder / "frame2.tif"), "frame2.tif: 32-bit float images are not supported"
    )


def test_a_huge_image(tmp_path, caplog):
    side = int(MAX_PIXELS**0.5) + 8
    cv2.imwrite(str(tmp_path / "huge.png"), np.zeros((side, side), dtype=np.uint8))
    assert_refused(run_cli(tmp_path, caplog, tmp_path / "huge.png"), "huge.png", "megapixel limit")


def test_a_model_that_breaks_its_contract(tmp_path, caplog):
    model = onnx.load(asset_path("models/iknet.onnx"))
    for prop in model.metadata_props:
        if prop.key == "handedness":
            prop.value = "left"
    onnx.save(model, tmp_path / "left_iknet.onnx")
    folder = write_image_folder(tmp_path / "shots", synthetic_frames(2, size=(64, 48)))
    outcome = run_cli(tmp_path, caplog, folder, "--iknet", str(tmp_path / "left_iknet.onnx"))
    assert_refused(outcome, "left_iknet.onnx: metadata 'handedness' is 'left', expected 'right'")


@pytest.mark.parametrize(
    ("options", "fragment"),
    [
        (["--box", "500,500,40,40", "--crop", "track"], "box (500, 500, 40, 40) lies outside the 64 x 48 frame"),
        (["--smooth", "1.5"], "smooth is 1.5"),
        (["--start", "5", "--end", "2"], "need 0 ≤ start < end"),
        (["--overlay", "preview.gif"], "preview.gif: preview videos are"),
    ],
)
def test_settings_out_of_range(tmp_path, caplog, options, fragment):
    folder = write_image_folder(tmp_path / "shots", synthetic_frames(2, size=(64, 48)))
    assert_refused(run_cli(tmp_path, caplog, folder, *options), fragment)


def test_a_crop_view_count_without_symmetric_turns_is_refused(tmp_path):
    with pytest.raises(CaptureSettingsError, match="crop_views is 2; expected one of 1, 3, 5"):
        CaptureSettings(input=tmp_path, crop_views=2)
    with pytest.raises(SystemExit):  # argparse: "invalid choice: 4"
        cli.main(["capture", str(tmp_path), "-o", str(tmp_path / "out.npz"), "--crop-views", "4"])


def test_unsupported_outputs_and_missing_folders_are_refused(tmp_path, caplog):
    folder = write_image_folder(tmp_path / "shots", synthetic_frames(2, size=(64, 48)))
    assert cli.main(["capture", str(folder), "-o", str(tmp_path / "take.obj")]) == 1
    assert "take.obj: results are written as .npz, .blend, .fbx or .bvh" in caplog.text
    assert not (tmp_path / "take.obj").exists()
    # The output folder is checked before any work (and, for Blender formats, before bpy is imported).
    for name in ("take.npz", "take.fbx"):
        caplog.clear()
        assert cli.main(["capture", str(folder), "-o", str(tmp_path / "missing" / name)]) == 1
        assert "does not exist" in caplog.text


def test_outputs_that_would_overwrite_an_input_are_refused(tmp_path, caplog):
    video = write_video(tmp_path / "take.mp4", synthetic_frames(3, size=(64, 48)))
    footage = video.read_bytes()
    hand_model = tmp_path / "hand_model.npz"
    hand_model.write_bytes(asset_path("hand_model.npz").read_bytes())
    (tmp_path / "preview.mp4").symlink_to(video)
    cases = [
        (["-o", str(tmp_path / "out.npz"), "--overlay", str(tmp_path / "preview.mp4")], "preview.mp4"),
        (["-o", str(hand_model), "--hand-model", str(hand_model)], "hand_model.npz"),
    ]
    for options, name in cases:
        caplog.clear()
        assert cli.main(["capture", str(video), *options, "--crop", "full"]) == 1
        assert f"{name}: would overwrite the capture's input" in caplog.text
    assert video.read_bytes() == footage and hand_model.read_bytes() == asset_path("hand_model.npz").read_bytes()
    assert not (tmp_path / "out.npz").exists()
    with pytest.raises(CaptureSettingsError, match=r"hand_model\.npz: would overwrite the capture.s input"):
        CaptureSettings(input=video, output=asset_path("hand_model.npz"))  # the bundled model, used by default


def test_an_output_that_is_a_folder_is_refused_before_the_capture(tmp_path, caplog):
    folder = write_image_folder(tmp_path / "shots", synthetic_frames(2, size=(64, 48)))
    for name in ("take.npz", "take.fbx", "preview.mp4"):
        (tmp_path / name).mkdir()
    assert_refused(
        run_cli(tmp_path, caplog, folder, "--overlay", str(tmp_path / "preview.mp4")), "preview.mp4: is a folder"
    )
    caplog.clear()
    assert cli.main(["capture", str(folder), "-o", str(tmp_path / "take.fbx")]) == 1
    assert "take.fbx: is a folder; name a file to write" in caplog.text


@pytest.mark.parametrize(
    ("options", "fragment"),
    [
        (["--focal", "inf"], "focal is inf"),
        (["--box", "0,0,1000,1000", "--crop", "track"], "box (0, 0, 1000, 1000) is over 2 times the 64 x 48 frame"),
        (["--box", "0,0,30,30"], "box (0, 0, 30, 30): a start box is for crop 'track'"),
    ],
)
def test_numbers_that_parse_but_cannot_be_used_are_refused(tmp_path, caplog, options, fragment):
    folder = write_image_folder(tmp_path / "shots", synthetic_frames(2, size=(64, 48)))
    assert_refused(run_cli(tmp_path, caplog, folder, *options), fragment)


def test_a_box_that_is_not_a_number_is_an_argument_error(tmp_path, capsys):
    for box in ("inf,0,50,50", "nan,0,50,50"):
        with pytest.raises(SystemExit):
            cli.main(["capture", str(tmp_path), "-o", str(tmp_path / "out.npz"), "--box", box])
        assert f"expected x,y,w,h in pixels, got '{box}'" in capsys.readouterr().err


def test_a_range_past_the_end_of_a_video_says_so(tmp_path, caplog):
    video = write_video(tmp_path / "short.mp4", synthetic_frames(6, size=(64, 48)))
    outcome = run_cli(tmp_path, caplog, video, "--start", "40", "--hand", "auto")
    assert_refused(outcome, "short.mp4: no frame from frame 40 on", "6 frames")
    assert not any("hand auto" in line for line in outcome[1])  # no choice of hand is made over no frames


def test_footage_without_a_hand_is_captured_with_a_warning(tmp_path, caplog):
    flat = [np.full((96, 128, 3), 128, dtype=np.uint8)] * 3
    status, lines, written = run_cli(tmp_path, caplog, write_image_folder(tmp_path / "wall", flat))
    assert status == 0 and written
    assert any("wall: no hand found in 3 of 3 frames" in line for line in lines), lines
