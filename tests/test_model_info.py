import json
from pathlib import Path

import pytest

from addon import cli
from addon.core.metadata_summary import LINE_WIDTH, TEXT_LINES, metadata_lines
from training.export.metadata import names_local_path, read_metadata

REPOSITORY = Path(__file__).resolve().parents[1]
SHIPPED = sorted(path.name for path in (REPOSITORY / "assets" / "models").glob("*.onnx"))
LOCAL_ROOTS = ("/work", "/tmp", "/home", "/root")
SCREEN_LINES = 60


def leaves(value):
    """Every number and string inside a JSON value."""
    if isinstance(value, dict):
        return [leaf for item in value.values() for leaf in leaves(item)]
    if isinstance(value, list):
        return [leaf for item in value for leaf in leaves(item)]
    return [value]


def info(capsys, *arguments):
    assert cli.main(["info", *arguments]) == 0
    return capsys.readouterr().out.splitlines()


@pytest.mark.parametrize("name", SHIPPED)
def test_info_on_a_shipped_model_fits_a_screen_and_names_no_local_path(name, capsys, monkeypatch):
    monkeypatch.chdir(REPOSITORY)
    model = f"assets/models/{name}"
    lines = info(capsys, model)

    assert lines[0] == f"{model}:" and len(lines) <= SCREEN_LINES
    assert all(len(line) <= LINE_WIDTH for line in lines)
    text = "\n".join(lines)
    assert not names_local_path(text) and not any(root in text for root in LOCAL_ROOTS)
    for key in read_metadata(REPOSITORY / model):
        assert any(line.startswith(f"  {key} ") for line in lines), f"{key} is missing from the summary"


@pytest.mark.parametrize("name", SHIPPED)
def test_info_full_prints_every_value_whole(name, capsys, monkeypatch):
    monkeypatch.chdir(REPOSITORY)
    model = f"assets/models/{name}"
    summary, lines = info(capsys, model), info(capsys, "--full", model)
    text = "\n".join(lines)

    assert len(lines) > len(summary) or len(text) > len("\n".join(summary))
    for key, value in read_metadata(REPOSITORY / model).items():
        try:
            parsed = json.loads(value)
        except ValueError:
            parsed = value
        if isinstance(parsed, dict | list):
            assert all(json.dumps(leaf, ensure_ascii=False) in text for leaf in leaves(parsed)), key
        else:
            assert value in text, key


def test_a_long_value_is_summarised_and_full_gives_it_back():
    data = {"augment": {f"p{i}": 0.1 * i for i in range(18)}, "dirs": [{"path": "a"}, {"path": "b"}]}
    data |= {"dataset": "rendered", "note": "x" * 200, "images": 2240}
    metadata = {
        "handedness": "right",
        "joint_order": ",".join(f"joint_{i:02d}" for i in range(21)),
        "licence": " ".join(["word"] * 120),
        "training_data": json.dumps(data, sort_keys=True),
    }

    lines, cut = metadata_lines(metadata)

    assert cut == 2 and all(len(line) <= LINE_WIDTH for line in lines)
    assert lines[0] == "  handedness     right"
    joint_lines = lines[1:3]  # 21 names fit two lines, broken after a comma, nothing cut
    assert joint_lines[0].startswith("  joint_order    joint_00,") and joint_lines[0].endswith(",")
    assert "".join(line[len("  joint_order    ") :] for line in joint_lines) == metadata["joint_order"]
    licence = lines[3 : 3 + TEXT_LINES]
    assert licence[0].startswith("  licence        word word") and licence[-1].endswith(
        f"… ({120 * 5 - 1:,} characters)"
    )
    summary = lines[3 + TEXT_LINES]
    assert summary.startswith("  training_data  {augment {18}, dataset rendered, dirs [2], images 2240, note xxx")
    assert summary.endswith(f"…}} ({len(metadata['training_data']):,} characters)") and len(lines) == 4 + TEXT_LINES

    full, cut = metadata_lines(metadata, full=True)
    assert cut == 0 and f"  licence        {metadata['licence']}" in full
    start = full.index("  training_data")
    assert json.loads("\n".join(full[start + 1 :])) == data
