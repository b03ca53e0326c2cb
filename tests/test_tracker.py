import numpy as np
import pytest

from addon.core.crop_framing import CropFraming, turn_matrix, wrap_angle
from addon.core.hand_model import default_hand_model
from addon.core.skeleton import NUM_JOINTS, REFERENCE_BONE
from addon.inference.tracker import CROP_SIZE, CropBox, HandTracker, TrackerSettings, framed_box, search_boxes

UPRIGHT = CropFraming(size=224, box_scale=1.6, upright=True)


def box_at(left, top, side, crop_size=CROP_SIZE):
    """The unturned box whose first covered column and row are ``left`` and ``top``."""
    return CropBox.around(left + (side - 1) / 2, top + (side - 1) / 2, side, 0.0, crop_size)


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
    box = box_at(-7, 13, 256)
    uv = np.random.default_rng(0).uniform(-2, 130, (50, 2))
    assert np.allclose(box.from_frame(box.to_frame(uv)), uv)
    # Crop pixel u averages original pixels left + 2u and left + 2u + 1: its centre is their midpoint.
    assert np.allclose(box.to_frame([[0, 0], [127, 127]]), [[-7 + 0.5, 13 + 0.5], [-7 + 254.5, 13 + 254.5]])

    image = coordinate_image(320, 300)
    same_size = box_at(40, 50, CROP_SIZE).extract(image)
    assert np.array_equal(same_size, image[50:178, 40:168])
    halved = box_at(40, 50, 256).extract(image)
    expected = image[50:306, 40:296].astype(float)
    expected = expected[: 2 * 125].reshape(125, 2, 128, 2, 3).mean(axis=(1, 3))  # rows 300+ are padding
    assert np.abs(halved[:124].astype(float) - expected[:124]).max() <= 1.0
    # 2.6 frame pixels a crop pixel: halved once, then warped; each crop pixel still reads the frame where
    # ``to_frame`` puts it (channels twice the column and the row, so that a halving averages to whole numbers).
    v, u = np.mgrid[0:128, 0:128]
    doubled = np.stack((2 * u, 2 * v, np.zeros_like(u)), axis=-1).astype(np.uint8)
    for scale, points in ((2.6, ((3, 4), (20, 30), (44, 40))), (4.5, ((3, 4), (10, 12), (25, 20)))):  # halved 1, 2×
        uneven = box_at(5, 2, scale * CROP_SIZE)
        crop = uneven.extract(doubled).astype(float) / 2
        for u, v in points:  # frame pixels below 128
            x, y = uneven.to_frame([[u, v]])[0]
            assert abs(crop[v, u, 0] - x) <= 0.3 and abs(crop[v, u, 1] - y) <= 0.3, (scale, u, v)  # uint8, 1/32 px


def test_a_turned_box_reads_the_frame_turned():
    image = coordinate_image(400, 400)
    box = CropBox.around(199.5, 179.5, 128.0, np.pi / 2, 128)  # a quarter turn: crop pixels on frame pixels
    crop = box.extract(image).astype(int)
    for u, v in ((0, 0), (100, 30), (64, 127)):
        x, y = np.round(box.to_frame([[u, v]])[0]).astype(int)
        assert crop[v, u, 0] == x % 256 and crop[v, u, 1] == y % 256
    turned_up = box.to_frame([[64, 0]])[0] - box.to_frame([[64, 127]])[0]  # up the crop is …
    np.testing.assert_allclose(turned_up / np.linalg.norm(turned_up), turn_matrix(np.pi / 2).T @ [0, -1], atol=1e-9)


def test_boxes_leaving_the_image_are_padded_black():
    image = coordinate_image(100, 80)
    crop = box_at(-28, -48, CROP_SIZE).extract(image)
    assert crop.shape == (CROP_SIZE, CROP_SIZE, 3)
    assert not crop[:48].any() and not crop[:, :28].any()  # above and left of the image
    assert np.array_equal(crop[48:, 28:], image[:80, :100])
    assert not crop[48 + 80 :].any() and not crop[:, 28 + 100 :].any()  # below and right
    assert not box_at(500, 500, 64).extract(image).any()
    assert not box_at(500, 500, 640).extract(image).any()  # averaged down first, still nothing there


def test_full_frame_box_is_the_centred_square():
    box = CropBox.full_frame((160, 120))
    assert box == box_at(0, -20, 160)
    assert box.centre == pytest.approx((79.5, 59.5))
    assert CropBox.full_frame((160, 120), 224).crop_size == 224


def test_search_candidates_hold_anything_half_their_side_across_and_are_symmetric():
    size = (640, 360)
    boxes = search_boxes(size, (1.0, 0.55))
    assert boxes[0] == CropBox.full_frame(size)
    small = boxes[1:]
    assert len(small) == 6 * 3 and {b.side for b in small} == {198}
    # Every 99 px square of the frame lies wholly inside some box (box edges half a pixel outside its pixels).
    edges = [(b.centre_x - 99, b.centre_y - 99) for b in small]
    for left in range(0, 640 - 99 + 1, 7):
        for top in range(0, 360 - 99 + 1, 7):
            inside = [
                x <= left - 0.5 and y <= top - 0.5 and left + 98.5 <= x + 198 and top + 98.5 <= y + 198
                for x, y in edges
            ]
            assert any(inside), (left, top)
    centres = sorted({b.centre_x for b in small})
    assert all(abs(a + b - 639) <= 1e-9 for a, b in zip(centres, reversed(centres), strict=True))  # mirror symmetric


def test_joint_crop_is_the_unsmoothed_tracker_box():
    tracker = HandTracker((640, 480))
    uv = np.array([[100.0, 200.0], [180.0, 260.0]] + [[140.0, 230.0]] * (NUM_JOINTS - 2))
    box = tracker.joint_crop(uv)
    assert box.side == pytest.approx(104) and box.centre == pytest.approx((140.0, 230.0))  # 1.3 × 80 px
    assert tracker.joint_crop(np.full((NUM_JOINTS, 2), 50.0)).side == TrackerSettings().min_size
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
        assert used.side >= settings.min_size and used.angle == 0.0
        if frame > 10:
            # The hand stays inside the box it is cropped with, and the box hugs it (about 1.3× its extent).
            crop = used.from_frame(uv)
            assert np.all(crop >= -0.5) and np.all(crop < CROP_SIZE - 0.5)
            side = framed_box(uv, tracker.framing, settings.min_size).side
            assert 0.85 * side < used.side < 1.15 * side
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


def test_the_box_grows_with_the_hand_at_the_smoothing_and_shrinks_more_slowly():
    image_size = (640, 480)
    hand = hand_track(1, image_size)[0]
    centre = hand.mean(axis=0)
    settings = TrackerSettings(smoothing=0.6, shrink_smoothing=0.2)
    start = framed_box(hand, CropFraming(), settings.min_size)
    for scale, weight in ((1.5, 0.6), (0.5, 0.2)):
        tracker = HandTracker(image_size, settings, start=start)
        moved = (hand - centre) * scale + centre + 10.0
        tracker.update(tracker.box, moved, np.full(21, 0.9))
        target = framed_box(moved, CropFraming(), settings.min_size)
        assert tracker.box.side == pytest.approx(start.side * (target.side / start.side) ** weight)
        # The centre follows at the smoothing either way.
        assert tracker.box.centre_x == pytest.approx(start.centre_x + 0.6 * (target.centre_x - start.centre_x))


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
            local, whole, *_ = tracker.search_stages()
            assert local == [CropBox.around(*good.centre, good.side * k) for k in settings.local_scales]
            assert whole == [CropBox.full_frame(image_size)]
            tracker.update(whole[0], uv, low, searched=True)
        else:
            assert tracker.box == (good if not searches else CropBox.full_frame(image_size))
            tracker.update(tracker.box, uv, low)
    # First search after 3 low frames, then waits of 6, 12, 12, ... frames.
    assert searches[:5] == [3, 10, 23, 36, 49]
    # A confident search resumes tracking around the joints it found.
    tracker.update(tracker.search_stages()[2][0], uv, high, searched=True)
    tracker.update(tracker.box, uv, high)
    assert not tracker.needs_search and tracker.box.side < 0.5 * CropBox.full_frame(image_size).side


def test_a_search_tries_the_last_good_box_first_and_then_the_rest_of_the_grid():
    image_size = (320, 240)
    settings = TrackerSettings()
    tracker = HandTracker(image_size, settings)
    stages = tracker.search_stages()
    assert stages == [search_boxes(image_size, (scale,)) for scale in settings.search_scales]  # largest first
    assert tracker.search_stages(grid_by_scale=False) == [search_boxes(image_size, settings.search_scales)]
    first = [box for stage in stages for box in stage]
    uv = hand_track(1, image_size)[0]
    tracker.update(first[3], uv, np.full(21, 0.9), searched=True)
    good = tracker.box
    local, *grids = tracker.search_stages()
    grid = [box for stage in grids for box in stage]
    assert local[0] == good and local[1] == CropBox.around(*good.centre, good.side * settings.local_scales[1])
    assert set(grid) == set(first) - set(local) and len(grid) == len(set(grid))
    # The user's box counts as seen; a stage keeps no box an earlier one has, and no stage is empty.
    whole = CropBox.full_frame(image_size)
    local, *grids = HandTracker(image_size, settings, start=whole).search_stages()
    assert local[0] == whole and all(whole not in grid for grid in grids) and all(grids)
    (only,) = HandTracker(image_size, TrackerSettings(search_scales=(1.0,), local_scales=(1.0,)), whole).search_stages()
    assert only == [whole]
    with pytest.raises(ValueError, match="search_scales"):
        TrackerSettings(search_scales=())
    assert tracker.is_confident(np.full(21, settings.min_confidence + 1e-3))
    assert not tracker.is_confident(np.full(21, settings.min_confidence - 1e-3))
    tracker.forget()  # a search's hand taken back: its box is no place to start the next search
    assert tracker.search_stages() == stages


def test_an_upright_framing_turns_the_box_with_the_hand_and_smooths_the_turn():
    image_size = (640, 480)
    rest = hand_track(1, image_size)[0]
    wrist, middle_mcp = REFERENCE_BONE
    unsmoothed = TrackerSettings(smoothing=1.0, shrink_smoothing=1.0)
    tracker = HandTracker(image_size, unsmoothed, CropBox.around(320, 240, 200), UPRIGHT)
    assert tracker.box.crop_size == 224  # the user's box, read at the model's size
    centre = rest.mean(axis=0)
    for degrees in (0.0, 50.0, 120.0):
        uv = (rest - centre) @ turn_matrix(np.radians(degrees)).T + centre
        tracker.update(tracker.box, uv, np.ones(NUM_JOINTS))
        crop = tracker.box.from_frame(uv)
        up = crop[middle_mcp] - crop[wrist]
        assert up[1] < 0 and abs(up[0]) < 1e-6 * abs(up[1])  # wrist → middle MCP points up the crop
        low, high = crop.min(axis=0), crop.max(axis=0)
        assert np.max(high - low) == pytest.approx(224 / 1.6)
    smoothed = HandTracker(image_size, TrackerSettings(smoothing=0.5), tracker.box, UPRIGHT)
    before = smoothed.box.angle
    turned = (rest - centre) @ turn_matrix(np.radians(-100.0)).T + centre
    smoothed.update(smoothed.box, turned, np.ones(NUM_JOINTS))
    target = framed_box(turned, UPRIGHT, 32.0).angle
    assert smoothed.box.angle == pytest.approx(wrap_angle(before + 0.5 * wrap_angle(target - before)))
    assert abs(wrap_angle(target - before)) > np.radians(90)  # a large turn, smoothed the short way round
