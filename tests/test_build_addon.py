"""build_addon's staged manifests: each Python line's zip says which Blenders it is for."""

import tomllib

import pytest

import build_addon
from build_addon import PYTHON_LINES, BuildError, staged_manifest, zip_name

COMMITTED = (build_addon.SOURCE_DIR / build_addon.MANIFEST).read_text(encoding="utf-8")


def test_each_line_gets_its_blender_bounds_and_its_wheels():
    older, newer = PYTHON_LINES
    assert (older.python, newer.python) == ("3.11", "3.13")
    assert older.blender_max == newer.blender_min  # the lines meet: every Blender from 4.4 on has one zip
    for line in PYTHON_LINES:
        wheel = f"onnxruntime-1.32.0-cp{line.python.replace('.', '')}-none-any.whl"
        manifest = tomllib.loads(staged_manifest(COMMITTED, ["linux-x64"], [wheel], line))
        assert manifest["blender_version_min"] == line.blender_min
        assert manifest.get("blender_version_max") == line.blender_max
        assert manifest["platforms"] == ["linux-x64"] and manifest["wheels"] == [f"./wheels/{wheel}"]
        assert manifest["id"] == tomllib.loads(COMMITTED)["id"]
    assert zip_name("0.1.0", older, "linux-x64") == "handmocap-0.1.0-blender-4.4-5.0-linux_x64.zip"
    assert zip_name("0.1.0", newer, "macos-arm64") == "handmocap-0.1.0-blender-5.1-macos_arm64.zip"


def test_a_committed_manifest_with_generated_fields_is_refused():
    text = COMMITTED.replace(
        'blender_version_min = "4.4.0"', 'blender_version_min = "4.4.0"\nblender_version_max = "6.0.0"'
    )
    with pytest.raises(BuildError, match="must not set blender_version_max"):
        staged_manifest(text, ["linux-x64"], [], PYTHON_LINES[0])
