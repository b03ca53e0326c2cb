import math
import subprocess
import sys

import pytest

from addon import cli
from addon.core.key_plan import key_settings


def test_help_lists_commands():
    result = subprocess.run([sys.executable, "-m", "addon.cli", "--help"], capture_output=True, text=True, check=False)
    assert result.returncode == 0
    assert "hand-model" in result.stdout


def test_hand_model_summary(capsys):
    assert cli.main(["hand-model"]) == 0
    out = capsys.readouterr().out
    assert "vertices:" in out and "index_mcp → index_pip" in out


def test_missing_model_is_a_clear_error(tmp_path, caplog):
    assert cli.main(["hand-model", str(tmp_path / "nope.npz")]) == 1
    assert "nope.npz" in caplog.text


def test_bench_times_the_bundled_clip_by_default(capsys):
    assert cli.main(["bench", "--crop-views", "1", "--end", "4"]) == 0
    table = capsys.readouterr().out
    assert "hand.mp4" in table and "4 frames" in table
    assert all(stage in table for stage in ("decode", "detnet", "iknet"))


def test_a_file_that_is_no_video_gets_one_line_and_no_opencv_notes(tmp_path):
    fake = tmp_path / "notes.mp4"
    fake.write_text("not a video\n")
    command = [sys.executable, "-m", "addon.cli", "capture", str(fake), "-o", str(tmp_path / "out.npz")]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    assert result.returncode == 1
    # OpenCV's "[ WARN:0@0.04] global cap.cpp:215 open VIDEOIO(FFMPEG): …" and FFmpeg's "moov atom not found" are gone.
    assert result.stderr.splitlines() == [
        f"ERROR: {fake}: not a readable video or image (unsupported format or truncated file)"
    ]


def test_batch_without_dask_says_which_setup_to_run(tmp_path, monkeypatch, caplog):
    for module in ("addon.batch.runner", "addon.batch.worker"):
        monkeypatch.delitem(sys.modules, module, raising=False)
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if the batch extra were not installed
    assert cli.main(["batch", str(tmp_path), "--out-dir", str(tmp_path / "out")]) == 1
    assert "handmocap batch needs Dask (the batch extra): bash scripts/setup.sh inference batch" in caplog.text
    assert not (tmp_path / "out").exists()


def test_key_reduction_options_become_key_settings(capsys):
    parser = cli.build_parser()
    args = parser.parse_args(["capture", "take.mp4", "-o", "take.blend", "--reduce-keys", "--rotation-tolerance", "1"])
    settings = key_settings(args)
    assert settings.reduce and settings.rotation_tolerance == pytest.approx(math.radians(1.0))
    assert settings.location_tolerance == pytest.approx(0.001)
    assert not key_settings(parser.parse_args(["capture", "take.mp4", "-o", "take.blend"])).reduce
    with pytest.raises(SystemExit):
        parser.parse_args(["capture", "take.mp4", "-o", "take.blend", "--location-tolerance", "-1"])
    assert "expected a tolerance above 0, got -1" in capsys.readouterr().err
