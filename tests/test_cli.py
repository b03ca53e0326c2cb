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
