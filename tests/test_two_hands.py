"""Both hands: which readings are one hand, how found hands are given to the sides, the per-frame assembly, and the
capture of a one-hand clip with ``--hand both``."""

import numpy as np
import pytest

from addon.core.assets import SAMPLE_CLIP, SAMPLE_TRUTH, asset_path
from addon.core.capture_result import CaptureResult
from addon.core.take import Take
from addon.inference import two_hands
from addon.inference.palm_detector import PalmDetection
from addon.inference.pipeline import CaptureSettings, CaptureSettingsError, capture_take, run_capture
from addon.inference.tracker import HandTracker
from addon.inference.two_hands import overlapping, palm_of, same_hand


@pytest.fixture(scope="module")
def hand_uv():
    """``(21, 2)`` pixels of the sample's hand on its first frame (about 100 px across)."""
    return CaptureResult.load(asset_path(SAMPLE_TRUTH)).joints_uv[0]


def test_one_hand_read_twice_is_one_hand_even_with_its_fingers_named_the_other_way(hand_uv):
    size = np.ptp(hand_uv, axis=0).max()
    assert same_hand(hand_uv, hand_uv + 0.05 * size)
    # thumb ↔ little, index ↔ ring: what a hand read in the other side's view may give
    swapped = hand_uv[[0, 17, 18, 19, 20, 13, 14, 15, 16, 9, 10, 11, 12, 5, 6, 7, 8, 1, 2, 3, 4]]
    assert same_hand(hand_uv, swapped)
    assert not same_hand(hand_uv, hand_uv + np.array([0.5 * size, 0.0]))
    assert not same_hand(hand_uv, hand_uv + np.array([0.0, 0.3 * size]))


def test_a_reading_overlapping_another_hand_is_not_clear_of_it(hand_uv):
    width, height = np.ptp(hand_uv, axis=0)
    assert overlapping(hand_uv, hand_uv + np.array([0.5 * width, 0.0]))  # half of the box shared
    assert not overlapping(hand_uv, hand_uv + np.array([0.8 * width, 0.0]))  # a fifth
    assert not overlapping(hand_uv, hand_uv + np.array([width + 1.0, height + 1.0]))


def test_a_palm_is_the_palm_of_the_hand_whose_wrist_and_middle_knuckle_it_marks(hand_uv):
    keypoints = np.zeros((7, 2))
    keypoints[0], keypoints[2] = hand_uv[0] + 3.0, hand_uv[9] - 3.0
    palm = PalmDetection(0.9, np.array([*hand_uv[[0, 9]].mean(axis=0), 40.0, 40.0]), keypoints)
    assert palm_of(palm, hand_uv)
    assert not palm_of(palm, hand_uv + np.array([60.0, 0.0]))


def test_every_way_to_give_two_hands_to_two_sides_is_tried():
    options = {tuple(option) for option in two_hands._assignments(2, ["right", "left"])}
    singles = {((k, side),) for k in (0, 1) for side in ("right", "left")}
    pairs = {((0, "right"), (1, "left")), ((0, "left"), (1, "right"))}
    assert options == singles | pairs
    assert {tuple(option) for option in two_hands._assignments(1, ["left"])} == {((0, "left"),)}


def test_a_tracks_frames_without_its_hand_hold_its_nearest_frame_with_it_and_no_confidence():
    track = two_hands._Track("left", HandTracker((400, 300)))
    index = np.arange(10, 17)
    for frame, value in ((12, 1.0), (13, 2.0), (16, 3.0), (17, 4.0), (18, 5.0)):
        uv = np.full((21, 2), value)
        track.rows.append(frame, uv, np.full((21, 3), value), np.full(21, 0.5))
    track.rows.drop_last(2)  # 17 and 18 taken back, as a search's hand not found again
    readable = index != 15
    hand = two_hands._assemble(track, index, readable)
    assert list(hand.present) == [False, False, True, True, False, False, True]
    # 10, 11 → 12; 14 → 13 (nearer than 16); 15 → 16
    assert list(hand.detections.uv[:, 0, 0]) == [1.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0]
    assert np.array_equal(hand.detections.confidence[:, 0], [0, 0, 0.5, 0.5, 0, 0, 0.5])
    assert hand.detections.hand == "left" and list(hand.detections.readable) == list(readable)


def test_both_hands_need_their_own_crops_and_no_start_box(tmp_path):
    clip = asset_path(SAMPLE_CLIP)
    with pytest.raises(CaptureSettingsError, match="hand 'both' follows each hand in its own crop"):
        CaptureSettings(input=clip, hand="both", crop="full")
    with pytest.raises(CaptureSettingsError, match="a start box is one hand's"):
        CaptureSettings(input=clip, hand="both", box=(10, 10, 100, 100))
    with pytest.raises(CaptureSettingsError, match="use capture_take"):
        run_capture(CaptureSettings(input=clip, hand="both"))


def test_both_hands_on_a_one_hand_clip_find_one_hand_and_no_phantom_second_one(tmp_path):
    reports = []
    out = tmp_path / "both.npz"
    settings = CaptureSettings(input=asset_path(SAMPLE_CLIP), output=out, hand="both", crop_views=1)
    take = capture_take(settings, report=lambda level, message: reports.append((level, message)))
    truth = CaptureResult.load(asset_path(SAMPLE_TRUTH))
    # The hand sits mid-frame: either side may take it, but one side only, on most frames, close to the truth.
    assert len(take) == 1 and Take.load(out).sides == take.sides
    hand = take.hands[0]
    error_px = np.linalg.norm(hand.joints_uv - truth.joints_uv, axis=-1).mean(axis=1)
    assert hand.present.mean() > 0.9 and error_px[hand.present].mean() < 15.0
    assert np.all(hand.confidence[~hand.present] == 0.0)
    other = "left" if hand.hand == "right" else "right"
    assert (
        "WARNING",
        f"{asset_path(SAMPLE_CLIP)}: no {other} hand found on any frame; the take holds the {hand.hand} hand",
    ) in reports
