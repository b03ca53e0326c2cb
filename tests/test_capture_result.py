import re

import numpy as np
import pytest

from addon.core import capture_result, rotations
from addon.core.capture_result import CaptureResult, CaptureResultError
from addon.core.skeleton import JOINT_NAMES

DESIGN_FIELDS = {
    "joints_uv": (5, 21, 2),
    "joints_xyz": (5, 21, 3),
    "quat_global": (5, 21, 4),
    "beta": (10,),
    "confidence": (5, 21),
    "frame_index": (5,),
    "fps": (),
    "image_size": (2,),
    "hand": (),
    "root_cam": (5, 3),
    "joint_names": (21,),
}


def make_result(frames=5, **overrides):
    rng = np.random.default_rng(3)
    values = dict(
        joints_uv=rng.uniform(0, 640, (frames, 21, 2)),
        joints_xyz=rng.normal(size=(frames, 21, 3)),
        quat_global=rotations.normalize(rng.normal(size=(frames, 21, 4))),
        beta=rng.normal(size=10),
        confidence=rng.uniform(size=(frames, 21)),
        frame_index=np.arange(frames) * 2 + 7,
        fps=29.97,
        image_size=(640, 480),
        hand="left",
        root_cam=rng.normal(size=(frames, 3)),
    )
    values.update(overrides)
    return CaptureResult(**values)


def test_save_and_load_round_trip_every_design_field(tmp_path):
    result = make_result()
    path = result.save(tmp_path / "take.npz")
    with np.load(path, allow_pickle=False) as data:
        assert {name: data[name].shape for name in data.files} == DESIGN_FIELDS
        assert str(data["hand"]) == "left" and tuple(data["joint_names"]) == JOINT_NAMES
    loaded = CaptureResult.load(path)
    for name in ("joints_uv", "joints_xyz", "quat_global", "beta", "confidence", "frame_index", "root_cam"):
        assert np.array_equal(getattr(loaded, name), getattr(result, name)), name
    assert (loaded.fps, loaded.image_size, loaded.hand) == (29.97, (640, 480), "left")
    assert np.allclose(loaded.times, (np.arange(5) * 2 + 7) / 29.97)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.npz"]


def test_root_cam_is_optional(tmp_path):
    loaded = CaptureResult.load(make_result(root_cam=None).save(tmp_path / "a.npz"))
    assert loaded.root_cam is None
    with np.load(tmp_path / "a.npz") as data:
        assert "root_cam" not in data.files


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"joints_uv": np.zeros((4, 21, 2))}, "joints_uv has shape \\(4, 21, 2\\), expected \\(5, 21, 2\\)"),
        ({"beta": np.zeros(9)}, "beta has shape"),
        ({"quat_global": np.ones((5, 21, 4))}, "not unit"),
        ({"confidence": np.full((5, 21), np.nan)}, "confidence has non-finite"),
        ({"frame_index": np.array([0, 1, 1, 2, 3])}, "not strictly increasing"),
        ({"hand": "both"}, "hand is 'both'"),
        ({"fps": 0.0}, "fps is 0.0"),
        ({"focal": np.nan}, "focal is nan"),
        ({"focal": -5.0}, "focal is -5.0"),
        ({"joint_names": tuple(reversed(JOINT_NAMES))}, "joint_names differ"),
    ],
)
def test_validation_names_the_field(override, message):
    with pytest.raises(CaptureResultError, match=message):
        make_result(**override)


def test_failed_save_leaves_no_partial_file_and_keeps_the_old_one(tmp_path, monkeypatch):
    path = make_result().save(tmp_path / "take.npz")
    before = path.read_bytes()

    def broken_write(path, arrays):
        path.write_bytes(b"PK\x03\x04 half an archive")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(capture_result, "write_npz", broken_write)
    with pytest.raises(CaptureResultError, match=re.escape("take.npz: could not write (No space left on device)")):
        make_result(frames=3).save(path)
    with pytest.raises(CaptureResultError, match=re.escape("new.npz: could not write")):
        make_result().save(tmp_path / "new.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.npz"]
    assert path.read_bytes() == before


def test_save_refuses_other_suffixes_and_missing_folders(tmp_path):
    with pytest.raises(CaptureResultError, match=re.escape("take.fbx: a capture result is saved as .npz")):
        make_result().save(tmp_path / "take.fbx")
    assert CaptureResult.load(make_result().save(tmp_path / "TAKE.NPZ")).num_frames == 5
    with pytest.raises(CaptureResultError, match="does not exist"):
        make_result().save(tmp_path / "nowhere" / "take.npz")


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(CaptureResultError, match=re.escape("missing.npz: no such capture file")):
        CaptureResult.load(tmp_path / "missing.npz")
    (tmp_path / "text.npz").write_text("not an archive")
    with pytest.raises(CaptureResultError, match=re.escape("text.npz: not a readable .npz capture")):
        CaptureResult.load(tmp_path / "text.npz")
    whole = make_result().save(tmp_path / "whole.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(whole[: len(whole) // 2])
    (tmp_path / "empty.npz").write_bytes(b"")
    for name in ("cut.npz", "empty.npz"):
        with pytest.raises(CaptureResultError, match=re.escape(f"{name}: not a readable .npz capture")):
            CaptureResult.load(tmp_path / name)
    arrays = make_result().arrays()
    arrays["fps"] = np.array([30.0, 30.0])
    np.savez(tmp_path / "two_rates.npz", **arrays)
    with pytest.raises(CaptureResultError, match=re.escape("two_rates.npz: capture member fps declares 2 float64")):
        CaptureResult.load(tmp_path / "two_rates.npz")
    arrays = make_result().arrays()
    del arrays["beta"], arrays["fps"]
    np.savez(tmp_path / "partial.npz", **arrays)
    with pytest.raises(CaptureResultError, match=re.escape("partial.npz: capture lacks beta, fps")):
        CaptureResult.load(tmp_path / "partial.npz")
    arrays = make_result().arrays()
    arrays["joints_xyz"] = arrays["joints_xyz"][:, :20]
    np.savez(tmp_path / "short.npz", **arrays)
    with pytest.raises(CaptureResultError, match=re.escape("short.npz: joints_xyz has shape")):
        CaptureResult.load(tmp_path / "short.npz")


def test_focal_and_source_round_trip_when_present(tmp_path):
    result = make_result(focal=512.5, source="clips/take 3.mp4")
    loaded = CaptureResult.load(result.save(tmp_path / "take.npz"))
    assert loaded.focal == 512.5 and loaded.source == "clips/take 3.mp4"
    bare = CaptureResult.load(make_result().save(tmp_path / "bare.npz"))
    assert bare.focal is None and bare.source.endswith("bare.npz")


def test_frame_times_of_a_variable_rate_capture_round_trip(tmp_path):
    times = np.array([0.0, 0.1, 0.2, 0.225, 0.25])
    loaded = CaptureResult.load(make_result(frame_time=times, frame_index=np.arange(5)).save(tmp_path / "vfr.npz"))
    assert np.array_equal(loaded.frame_time, times) and np.array_equal(loaded.times, times)
    assert CaptureResult.load(make_result().save(tmp_path / "cfr.npz")).frame_time is None
    with pytest.raises(CaptureResultError, match="frame_time is not strictly increasing"):
        make_result(frame_time=times[::-1])
