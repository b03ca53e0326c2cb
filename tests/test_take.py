"""Takes of one and two hands: the two file layouts, read back by one reader, and what they refuse."""

import dataclasses

import numpy as np
import pytest

from addon.core.capture_result import CaptureResult, CaptureResultError
from addon.core.npz_file import write_npz
from addon.core.take import Take
from tests.test_capture_result import make_result

FRAMES = 6


def two_hands(frames=FRAMES):
    """A right hand present on every frame but the last two, and a left hand present on the middle two."""
    right_present = np.arange(frames) < frames - 2
    left_present = np.isin(np.arange(frames), (2, 3))
    hands = []
    for side, present, seed in (("right", right_present, 1), ("left", left_present, 2)):
        base = make_result(frames, hand=side, source="clip.mp4", focal=500.0)
        confidence = np.where(present[:, None], np.random.default_rng(seed).uniform(0.4, 1.0, (frames, 21)), 0.0)
        hands.append(dataclasses.replace(base, confidence=confidence, present=present, beta=base.beta + seed))
    return Take(tuple(reversed(hands)))  # given left first: the take orders them


def test_two_hand_file_holds_the_layout_of_the_docstring_and_reads_back(tmp_path):
    take = two_hands()
    assert take.sides == ("right", "left") and take.label == "right and left hands"
    path = take.save(tmp_path / "both.npz")
    with np.load(path, allow_pickle=False) as data:
        members = {name: data[name].shape for name in data.files}
        assert list(data["hands"]) == ["right", "left"]
    per_hand = {"joints_uv": (6, 21, 2), "joints_xyz": (6, 21, 3), "quat_global": (6, 21, 4), "beta": (10,)}
    per_hand |= {"confidence": (6, 21), "present": (6,), "root_cam": (6, 3)}
    shared = {"hands": (2,), "frame_index": (6,), "fps": (), "image_size": (2,), "joint_names": (21,)}
    shared |= {"source": (), "focal": ()}
    assert members == shared | {
        f"{side}/{name}": shape for side in ("right", "left") for name, shape in per_hand.items()
    }
    loaded = Take.load(path)
    assert loaded.sides == ("right", "left") and loaded.num_frames == FRAMES and loaded.focal == 500.0
    for side in ("right", "left"):
        for name in ("joints_uv", "joints_xyz", "quat_global", "beta", "confidence", "present", "root_cam"):
            assert np.array_equal(getattr(loaded[side], name), getattr(take[side], name)), (side, name)
        assert loaded[side].hand == side and loaded[side].source == "clip.mp4"
    assert list(loaded["left"].presence) == [False, False, True, True, False, False]


def test_one_hand_take_is_written_as_a_one_hand_capture_and_old_files_read_as_takes(tmp_path):
    result = make_result(hand="right")
    old = result.save(tmp_path / "old.npz")
    take = Take.load(old)
    assert take.sides == ("right",) and np.array_equal(take["right"].joints_uv, result.joints_uv)
    assert take["right"].present is None
    # presence of a file without `present`: the frames whose mean confidence says a hand (as the keys read it)
    assert np.array_equal(take["right"].presence, result.confidence.mean(axis=1) >= 0.3)
    again = Take((result,)).save(tmp_path / "again.npz")
    with np.load(old) as before, np.load(again) as after:
        assert before.files == after.files
    assert CaptureResult.load(again).hand == "right"


def test_a_one_hand_reader_refuses_a_two_hand_file_naming_its_hands(tmp_path):
    path = two_hands().save(tmp_path / "both.npz")
    with pytest.raises(CaptureResultError, match=r"both\.npz: holds the hands right, left; read it as a take"):
        CaptureResult.load(path)


def test_absent_frames_must_have_no_confidence():
    result = make_result(hand="right")
    with pytest.raises(CaptureResultError, match="confidence is not 0 on frames where present says"):
        dataclasses.replace(result, present=np.ones(result.num_frames, bool) & (np.arange(result.num_frames) != 1))
    with pytest.raises(CaptureResultError, match="present holds int64, expected booleans"):
        dataclasses.replace(result, present=np.ones(result.num_frames, dtype=np.int64))


def test_a_take_refuses_hands_of_different_footage_or_the_same_side_twice():
    right = make_result(hand="right")
    with pytest.raises(CaptureResultError, match="each side once, not right, right"):
        Take((right, right))
    left = dataclasses.replace(make_result(hand="left"), frame_index=right.frame_index + 1)
    with pytest.raises(CaptureResultError, match="the right and left hands differ in frame_index"):
        Take((right, left))
    with pytest.raises(CaptureResultError, match="one or two hands, not 0"):
        Take(())
    with pytest.raises(KeyError, match="holds no left hand"):
        Take((right,))["left"]


def test_malformed_two_hand_files_are_refused_naming_the_file_and_the_member(tmp_path):
    arrays = two_hands().arrays()
    cases = {
        "no_group": ({k: v for k, v in arrays.items() if k != "left/joints_uv"}, r"capture lacks left/joints_uv"),
        "bad_side": ({**arrays, "hands": np.array(["right", "north"])}, r"hands is \['right', 'north'\]"),
        "twice": ({**arrays, "hands": np.array(["left", "left"])}, r"hands is \['left', 'left'\]"),
        "numbers": ({**arrays, "hands": np.arange(2)}, "hands holds int64, expected text"),
        "present_kind": (
            {**arrays, "right/present": np.ones(FRAMES)},
            "right/present holds float64, expected booleans",
        ),
        "shape": ({**arrays, "left/beta": np.zeros(3)}, r"left hand: beta has shape \(3,\), expected \(10,\)"),
    }
    for name, (members, message) in cases.items():
        path = tmp_path / f"{name}.npz"
        write_npz(path, members)
        with pytest.raises(CaptureResultError, match=rf"{name}\.npz: .*{message}"):
            Take.load(path)


def test_info_describes_a_take_of_either_layout(tmp_path, capsys):
    from addon import cli

    path = two_hands().save(tmp_path / "both.npz")
    assert cli.main(["info", str(path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == (
        f"{path}: right and left hands (two-hand layout), 6 frames at 29.97 fps of clip.mp4, 640 x 480 px, "
        "focal 500.0 px"
    )
    assert lines[1].startswith("  right hand: in view on 4 of 6 frames (absent on 15-17); mean joint confidence 0.")
    assert lines[2].startswith("  left hand: in view on 2 of 6 frames (absent on 7-9, 15-17); mean joint confidence")
    assert lines[2].endswith("; wrist placed in the camera") and len(lines) == 3
    one = make_result(hand="left", root_cam=None).save(tmp_path / "one.npz")
    assert cli.main(["info", str(one)]) == 0
    text = capsys.readouterr().out
    assert "left hand (one-hand layout), 5 frames" in text and text.rstrip().endswith("; wrist not placed")
    assert cli.main(["info", str(tmp_path / "missing.npz")]) == 1
