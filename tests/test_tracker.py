import numpy as np
import pytest

from addon.core.hand_model import default_hand_model
from addon.core.skeleton import NUM_JOINTS
from addon.inference.tracker import CROP_SIZE, CropBox, HandTracker, TrackerSettings, joint_box, search_boxes


def coordinate_image(width, height):
    """uint8 image whose red channel is the column and green the row (mod 256), blue 255."""
    v, u = np.mgrid[0:height, 0:width]
    return np.stack((u % 256, v % 256, np.full_like(u, 255)), axis=-1).astype(np.uint8)


def hand_track(frames, image_size):
    """(T, 21, 2) pixels of the rest hand circling the frame centre and growing, 90 → 150 px across."""
    rest = default_hand_model().rest_joints()[:, :2]
    rest = (rest - rest.mean(axis=0)) / np.ptp(rest, axis=0).max()
    t = np.arange(frames) / frames
    centre = np.stack((0.5 + 0.25 * np.cos(2 * np.pi * t), 0.5 + 0.25 * np.sin(2 * np.pi * t)), axis=-1)
    centre = centre * np.array(image_size)
    size = 90.0 + 60.0 * t
    return centre[:, None, :] + size[:, None, None] * rest[None]


def test_crop_mapping_round_trips_and_matches_the_pixels():
    box = CropBox(left=-7, top=13, size=256)
    uv = np.random.default_rng(0).uniform(-2, 130, (50, 2))
    assert np.allclose(box.from_frame(box.to_frame(uv)), uv)
    # Crop pixel u averages original pixels left + 2u and left + 2u + 1: its centre is their midpoint.
    assert np.allclose(box.to_frame([[0, 0], [127, 127]]), [[-7 + 0.5, 13 + 0.5], [-7 + 254.5, 13 + 254.5]])

    image = coordinate_image(320, 300)
    same_size = CropBox(left=40, top=50, size=CROP_SIZE).extract(image)
    assert np.array_equal(same_size, image[50:178, 40:168])
    halved = CropBox(left=40, top=50, size=256).extract(image)
    expected = image[50:306, 40:296].astype(float)
    expected = expected[: 2 * 125].reshape(125, 2, 128, 2, 3).mean(axis=(1, 3))  # rows 300+ are padding
    assert np.abs(halved[:125].astype(float) - expected).max() <= 1.0


def test_boxes_leaving_the_image_are_padded_black():
    image = coordinate_image(100, 80)
    crop = CropBox(left=-28, top=-48, size=CROP_SIZE).extract(image)
    assert crop.shape == (CROP_SIZE, CROP_SIZE, 3)
    assert not crop[:48].any() and not crop[:, :28].any()  # above and left of the image
    assert np.array_equal(crop[48:, 28:], image[:80, :100])
    assert not crop[48 + 80 :].any() and not crop[:, 28 + 100 :].any()  # below and right
    assert not CropBox(left=500, top=500, size=64).extract(image).any()


def test_full_frame_box_is_the_centred_square():
    box = CropBox.full_frame((160, 120))
    assert (box.left, box.top, box.size) == (0, -20, 160)
    assert box.centre == pytest.approx((79.5, 59.5))
    assert CropBox.around(79.5, 59.5, 160) == box


def test_search_candidates_hold_anything_half_their_side_across_and_are_symmetric():
    size = (640, 360)
    boxes = search_boxes(size, (1.0, 0.55))
    assert boxes[0] == CropBox.full_frame(size)
    small = boxes[1:]
    assert len(small) == 6 * 3 and {b.size for b in small} == {198}
    # Every 99 px square of the frame lies wholly inside some box.
    for left in range(0, 640 - 99 + 1, 7):
        for top in range(0, 360 - 99 + 1, 7):
            assert any(
                b.left <= left and b.top <= top and left + 99 <= b.left + 198 and top + 99 <= b.top + 198 for b in small
            ), (left, top)
    lefts = sorted({b.left for b in small})
    assert all(abs(a + b + 198 - 640) <= 1 for a, b in zip(lefts, reversed(lefts), strict=True))  # mirror symmetric


def test_joint_crop_is_the_unsmoothed_tracker_box():
    tracker = HandTracker((640, 480))
    uv = np.array([[100.0, 200.0], [180.0, 260.0]] + [[140.0, 230.0]] * (NUM_JOINTS - 2))
    box = tracker.joint_crop(uv)
    assert box.size == 104 and box.centre == pytest.approx((140.0, 230.0), abs=0.5)  # 1.3 × 80 px
    assert tracker.joint_crop(np.full((NUM_JOINTS, 2), 50.0)).size == TrackerSettings().min_size
    tracker.update(CropBox.full_frame((640, 480)), uv, np.ones(NUM_JOINTS), searched=True)
    assert tracker.box == box  # a confident search moves the box to exactly this crop


def test_tracker_follows_a_moving_growing_target():
    image_size = (640, 480)
    track = hand_track(120, image_size)
    settings = TrackerSettings()
    tracker = HandTracker(image_size, settings, start=CropBox.around(*track[0].mean(axis=0), 200))
    assert not tracker.needs_search
    confident = np.full(21, 0.9)
    for frame, uv in enumerate(track):
        used = tracker.box
        assert isinstance(used.size, int) and used.size >= settings.min_size  # square by construction
        if frame > 10:
            # The hand stays inside the box it is cropped with, and the box hugs it (about 1.3× its extent).
            assert np.all(uv >= [used.left, used.top]) and np.all(uv < [used.left + used.size, used.top + used.size])
            _, _, side = joint_box(uv, settings.box_scale, settings.min_size)
            assert 0.85 * side < used.size < 1.15 * side
            # It trails the target (8 px per frame here) by the frame of delay plus the smoothing's lag.
            target = 0.5 * (uv.min(axis=0) + uv.max(axis=0))
            assert np.linalg.norm(np.array(used.centre) - target) < 0.15 * side
        tracker.update(used, uv, confident)
    assert not tracker.needs_search


def test_smoothing_damps_jitter():
    image_size = (640, 480)
    rng = np.random.default_rng(4)
    still = hand_track(1, image_size)[0]
    tracker = HandTracker(image_size, TrackerSettings(smoothing=0.3), start=CropBox.around(320, 240, 150))
    centres = []
    for _ in range(60):
        uv = still + rng.normal(0, 4.0, 2)
        used = tracker.box
        tracker.update(used, uv, np.full(21, 0.9))
        centres.append(tracker.box.centre)
    assert np.std(np.array(centres)[20:], axis=0).max() < 0.6 * 4.0


def test_lost_hand_triggers_searches_that_back_off():
    image_size = (320, 240)
    settings = TrackerSettings(lost_after=3, max_backoff=12)
    tracker = HandTracker(image_size, settings, start=CropBox.around(100, 100, 80))
    uv = hand_track(1, image_size)[0]
    low, high = np.full(21, 0.05), np.full(21, 0.9)
    tracker.update(tracker.box, uv, high)
    good = tracker.box
    searches = []
    for frame in range(60):
        searched = tracker.needs_search
        if searched:
            searches.append(frame)
            local, grid = tracker.search_stages()
            assert local == [CropBox.around(*good.centre, good.size * k) for k in settings.local_scales]
            assert grid[0] == CropBox.full_frame(image_size)
            tracker.update(grid[0], uv, low, searched=True)
        else:
            assert tracker.box == (good if not searches else CropBox.full_frame(image_size))
            tracker.update(tracker.box, uv, low)
    # First search after 3 low frames, then waits of 6, 12, 12, ... frames.
    assert searches[:5] == [3, 10, 23, 36, 49]
    # A confident search resumes tracking around the joints it found.
    tracker.update(tracker.search_stages()[1][1], uv, high, searched=True)
    tracker.update(tracker.box, uv, high)
    assert not tracker.needs_search and tracker.box.size < 0.5 * CropBox.full_frame(image_size).size


def test_a_search_tries_the_last_good_box_first_and_then_the_rest_of_the_grid():
    image_size = (320, 240)
    settings = TrackerSettings()
    tracker = HandTracker(image_size, settings)
    (first,) = tracker.search_stages()
    assert first == search_boxes(image_size, settings.search_scales)
    uv = hand_track(1, image_size)[0]
    tracker.update(first[3], uv, np.full(21, 0.9), searched=True)
    good = tracker.box
    local, grid = tracker.search_stages()
    assert local[0] == good and local[1] == CropBox.around(*good.centre, good.size * settings.local_scales[1])
    assert set(grid) == set(first) - set(local) and len(grid) == len(set(grid))
    # The user's box counts as seen; a stage keeps no box an earlier one has, and no stage is empty.
    whole = CropBox.full_frame(image_size)
    local, grid = HandTracker(image_size, settings, start=whole).search_stages()
    assert local[0] == whole and whole not in grid
    (only,) = HandTracker(image_size, TrackerSettings(search_scales=(1.0,), local_scales=(1.0,)), whole).search_stages()
    assert only == [whole]
    with pytest.raises(ValueError, match="search_scales"):
        TrackerSettings(search_scales=())
    assert tracker.is_confident(np.full(21, settings.min_confidence + 1e-3))
    assert not tracker.is_confident(np.full(21, settings.min_confidence - 1e-3))
