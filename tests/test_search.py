"""The tracker's search (``detection._search``) with a stand-in for DetNet whose answers are known exactly.

The stand-in "sees" a white disc: its joints span the disc's bounding box in the crop and its confidence grows
with the share of the crop the disc fills, so a crop framing the disc as the tracker would is fully confident,
one holding it small is not, and one without it is zero.
"""

from pathlib import Path

import numpy as np
import pytest

from addon.core.crop_framing import CropFraming
from addon.inference.detection import SequenceDetections, _search, detect_sequence
from addon.inference.frame_source import open_frame_source
from addon.inference.runners import Detections
from addon.inference.timing import StageTimes
from addon.inference.tracker import CROP_SIZE, CropBox, HandTracker, TrackerSettings, search_boxes
from tests.media import write_video

IMAGE_SIZE = (320, 240)
DISC_CENTRE, DISC_RADIUS = (230.0, 80.0), 24.0


class DiscDetector:
    """``(N, 128, 128, 3)`` crops → ``Detections``: joints along the white disc's box diagonal, confidence
    ``min(1, 2.5 × white share)`` (a disc ~1.3× inside its crop fills ~46 %); counts the crops it ran on."""

    def __init__(self) -> None:
        self.crops = 0

    def __call__(self, crops: np.ndarray) -> Detections:
        self.crops += len(crops)
        uv = np.full((len(crops), 21, 2), CROP_SIZE / 2, dtype=np.float32)
        confidence = np.zeros((len(crops), 21), dtype=np.float32)
        for k, crop in enumerate(crops):
            rows, columns = np.nonzero(crop[..., 0] > 127)
            if len(rows):
                along = np.linspace(0.0, 1.0, 21)[:, None]
                low, high = np.array([columns.min(), rows.min()]), np.array([columns.max(), rows.max()])
                uv[k] = low + along * (high - low)
                confidence[k] = min(1.0, 2.5 * len(rows) / CROP_SIZE**2)
        return Detections(uv, np.zeros((len(crops), 21, 3), dtype=np.float32), confidence)


class DiscDetNet(DiscDetector):
    """The stand-in as ``detect_sequence`` takes a DetNet: read through the tracker's default framing."""

    framing = CropFraming()


def disc_image(centre: tuple[float, float] | None = DISC_CENTRE) -> np.ndarray:
    """A black frame with the white disc at ``centre`` (``None``: no disc)."""
    width, height = IMAGE_SIZE
    image = np.zeros((height, width, 3), np.uint8)
    if centre is not None:
        y, x = np.mgrid[:height, :width]
        image[(x - centre[0]) ** 2 + (y - centre[1]) ** 2 <= DISC_RADIUS**2] = 255
    return image


def tracked_discs(
    folder: Path, centres: list[tuple[float, float] | None], start: CropBox | None = None
) -> SequenceDetections:
    """``detect_sequence`` with the stand-in over a video of the disc at ``centres``, frame by frame (defaults)."""
    video = write_video(folder / "discs.avi", [disc_image(centre) for centre in centres])
    return detect_sequence(
        open_frame_source(video),
        DiscDetNet(),
        hand="right",
        crop="track",
        start=start,
        tracker_settings=TrackerSettings(),
        batch_size=1,
        auto_hand_frames=1,
        report=lambda level, message: None,
        progress=lambda done, total: None,
        should_cancel=lambda: False,
        times=StageTimes(),
    )


def best_box(boxes: list[CropBox], confidence: np.ndarray) -> CropBox:
    return boxes[int(np.argmax(confidence.mean(axis=1)))]


def test_a_first_search_tries_the_grid_a_scale_at_a_time_and_frames_the_disc_by_its_joints():
    tracker, detector, times = HandTracker(IMAGE_SIZE), DiscDetector(), StageTimes()
    stages = tracker.search_stages()
    assert [len(stage) for stage in stages] == [len(search_boxes(IMAGE_SIZE, (s,))) for s in (1.0, 0.75, 0.5)]
    boxes, found = _search(tracker, disc_image(), False, detector, None, times)
    # The whole frame holds the disc small; its re-crop around the joints frames it: the smaller grids are not run.
    assert boxes[0] == stages[0][0] and len(boxes) == 2 and detector.crops == times.detnet_crops == 2
    best = best_box(boxes, found.confidence)
    assert best == boxes[1] and found.confidence.mean(axis=1).max() == 1.0  # a re-crop around the joints won
    # Read off the whole frame, where the disc is 19 crop pixels across (2.5 px each), its box is 4 px off.
    assert np.allclose(best.centre, DISC_CENTRE, atol=1.5) and abs(best.side - 1.3 * 2 * DISC_RADIUS) < 5
    assert found.uv.shape == (len(boxes), 21, 2) and times.searches == 1


def test_a_search_near_the_last_good_box_stops_before_the_grid():
    last_good = CropBox.around(*DISC_CENTRE, 70)
    tracker, detector = HandTracker(IMAGE_SIZE, start=last_good), DiscDetector()
    local, *grids = tracker.search_stages()
    boxes, found = _search(tracker, disc_image(), False, detector, None, StageTimes())
    assert boxes[: len(local)] == local and not {box for grid in grids for box in grid} & set(boxes)
    assert detector.crops == len(boxes) <= len(local) + 2
    assert tracker.is_confident(found.confidence[int(np.argmax(found.confidence.mean(axis=1)))])


def test_a_search_whose_last_good_box_lost_the_disc_goes_on_to_the_grid():
    tracker, detector = HandTracker(IMAGE_SIZE, start=CropBox.around(60, 180, 60)), DiscDetector()
    local, *grids = tracker.search_stages()
    boxes, found = _search(tracker, disc_image(), False, detector, None, StageTimes())
    assert boxes[: len(local)] == local and set(grids[0]) <= set(boxes)
    assert np.allclose(best_box(boxes, found.confidence).centre, DISC_CENTRE, atol=1.5)


def test_a_mirrored_search_chooses_the_same_boxes():
    image = disc_image()
    plain = _search(HandTracker(IMAGE_SIZE), image, False, DiscDetector(), None, StageTimes())
    mirrored = _search(HandTracker(IMAGE_SIZE), image, True, DiscDetector(), None, StageTimes())
    assert plain[0] == mirrored[0] and np.array_equal(plain[1].confidence, mirrored[1].confidence)


def test_no_refinements_tries_only_the_stage_boxes():
    tracker = HandTracker(IMAGE_SIZE, TrackerSettings(search_refinements=0))
    stages = tracker.search_stages()
    boxes, _ = _search(tracker, disc_image(), False, DiscDetector(), None, StageTimes())
    # No stage frames the disc well enough to be sure of it, so every one is tried, each box once.
    assert boxes == [box for stage in stages for box in stage]


def test_the_palm_detectors_hands_are_tried_first_and_end_the_search_when_confident():
    proposal = CropBox.around(*DISC_CENTRE, 1.3 * 2 * DISC_RADIUS)
    tracker, detector, times = HandTracker(IMAGE_SIZE), DiscDetector(), StageTimes()
    boxes, found = _search(tracker, disc_image(), False, detector, lambda image: [proposal], times)
    assert boxes[0] == proposal and len(boxes) <= 2  # the proposal, perhaps its joint re-crop: no grid
    assert tracker.is_confident(found.confidence[0])
    missed = CropBox.around(60, 180, 50)
    boxes, _ = _search(HandTracker(IMAGE_SIZE), disc_image(), False, DiscDetector(), lambda image: [missed], times)
    assert boxes[0] == missed and set(HandTracker(IMAGE_SIZE).search_stages()[0]) <= set(boxes)


@pytest.mark.parametrize(
    ("shown", "users_box", "kept"), [(1, False, False), (2, False, False), (3, False, True), (1, True, True)]
)
def test_a_searchs_hand_counts_once_found_on_three_frames_in_a_row_and_a_users_box_from_the_first(
    tmp_path, shown, users_box, kept
):
    start = CropBox.around(*DISC_CENTRE, 1.3 * 2 * DISC_RADIUS) if users_box else None
    found = tracked_discs(tmp_path, [DISC_CENTRE] * shown + [None] * 5, start)
    confident = TrackerSettings().found_hand(found.confidence)
    assert np.array_equal(confident, [kept] * shown + [False] * 5)
    assert kept or not found.confidence[:shown].any()  # taken back: zero, as a frame without a hand reads


def test_a_searchs_hand_gone_on_the_next_frame_is_taken_back_and_the_next_search_finds_the_real_one(tmp_path):
    elsewhere = (80.0, 170.0)
    found = tracked_discs(tmp_path, [DISC_CENTRE] + [elsewhere] * 9)
    confident = TrackerSettings().found_hand(found.confidence)
    # Frame 0's disc is gone on frame 1; the tracker keeps its box for three low frames, then searches.
    assert np.array_equal(confident, [False] * 4 + [True] * 6) and not found.confidence[0].any()
    assert np.allclose(found.uv[4:].mean(axis=1), elsewhere, atol=2.0)
