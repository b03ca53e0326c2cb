import subprocess
import sys

from addon import cli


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
