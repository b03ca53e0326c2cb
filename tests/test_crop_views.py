from functools import partial

import cv2
import numpy as np
import pytest

from addon.core.skeleton import NUM_JOINTS
from addon.inference.crop_views import CROP_VIEWS, CropView, detect_views
from addon.inference.detection import _run_detnet
from addon.inference.runners import Detections
from addon.inference.timing import StageTimes

CROP_CENTRE = 63.5
"""The centre of a 128 px crop, crop pixels."""
TURNS = (CropView(0.0), CropView(10.0, 1.1), CropView(-20.0, 1.1), CropView(35.0, 0.9))


SPOT_RADIUS = 2.5
"""Standard deviation of the spot's Gaussian, crop pixels."""


def spot_crop(u: float, v: float) -> np.ndarray:
    """A black 128 × 128 RGB crop with a soft bright spot centred on crop pixel ``(u, v)``."""
    columns, rows = np.meshgrid(np.arange(128.0), np.arange(128.0))
    spot = 255.0 * np.exp(-((columns - u) ** 2 + (rows - v) ** 2) / (2 * SPOT_RADIUS**2))
    return np.repeat(spot[..., None], 3, axis=-1).round().astype(np.uint8)


def find_spot(crops: np.ndarray) -> Detections:
    """A stand-in DetNet for geometry: every joint at the crop's brightness centroid; xyz its offset from the
    centre in units of the spot's radius, so that like DetNet's it does not change with zoom (x right, y down,
    z = 1); confidence the crop's peak brightness."""
    weights = crops[..., 0].astype(np.float64)
    columns, rows = np.meshgrid(np.arange(128.0), np.arange(128.0))
    total = weights.sum(axis=(1, 2))
    uv = np.stack([(weights * columns).sum(axis=(1, 2)) / total, (weights * rows).sum(axis=(1, 2)) / total], axis=-1)
    spread = (weights * ((columns - uv[:, :1, None]) ** 2 + (rows - uv[:, 1:, None]) ** 2)).sum(axis=(1, 2)) / total
    radius = np.sqrt(spread / 2.0)
    xyz = np.concatenate([(uv - CROP_CENTRE) / radius[:, None], np.ones((len(crops), 1))], axis=-1)
    confidence = weights.max(axis=(1, 2)) / 255.0
    return Detections(
        np.repeat(uv[:, None], NUM_JOINTS, axis=1),
        np.repeat(xyz[:, None], NUM_JOINTS, axis=1),
        np.repeat(confidence[:, None], NUM_JOINTS, axis=1),
    )


@pytest.mark.parametrize("view", TURNS)
def test_view_matrix_is_opencvs_turn_and_zoom_about_the_crop_centre(view):
    expected = cv2.getRotationMatrix2D((CROP_CENTRE, CROP_CENTRE), view.angle_degrees, view.zoom)
    np.testing.assert_allclose(view.matrix(128), expected, atol=1e-12)


@pytest.mark.parametrize("view", TURNS)
def test_a_spot_found_in_a_view_maps_back_to_where_it_is_in_the_crop(view):
    crops = np.stack([spot_crop(40.0, 75.0), spot_crop(90.5, 30.0)])
    seen = find_spot(view.warp(crops)).uv[:, 0]
    np.testing.assert_allclose(view.uv_back(seen, 128), [[40.0, 75.0], [90.5, 30.0]], atol=0.2)


@pytest.mark.parametrize("view", TURNS)
def test_xyz_turns_back_as_the_image_does(view):
    # A joint offset from the centre turns with the image: its view-space x, y are the view's pixel offset
    # unzoomed, and xyz_back must return the crop's offset (x right, y down, as u and v).
    offsets = np.array([[30.0, -12.0], [-5.0, 44.0]])
    in_view = (view.matrix(128) @ np.column_stack((offsets + CROP_CENTRE, np.ones(2))).T).T - CROP_CENTRE
    xyz_in_view = np.column_stack((in_view / view.zoom, [0.3, -0.7]))
    np.testing.assert_allclose(view.xyz_back(xyz_in_view), np.column_stack((offsets, [0.3, -0.7])), atol=1e-9)


def test_views_are_combined_by_the_median_and_keep_the_crops_own_confidence():
    crops = np.stack([spot_crop(50.0, 60.0), spot_crop(70.0, 80.0)])
    r = SPOT_RADIUS
    calls = []

    def one_view_astray(batch: np.ndarray) -> Detections:
        calls.append(len(batch))
        found = find_spot(batch)
        found.uv[-len(crops) :] += 40.0  # the last view loses the spot; a mean of 5 would move 8 px
        found.xyz[-len(crops) :] += 40.0
        return found

    combined = detect_views(one_view_astray, crops, CROP_VIEWS)
    assert calls == [len(CROP_VIEWS) * len(crops)]  # one DetNet call for every view of every crop
    np.testing.assert_allclose(combined.uv[:, 0], [[50.0, 60.0], [70.0, 80.0]], atol=0.3)
    np.testing.assert_allclose(combined.xyz[:, 0], np.array([[-13.5, -3.5, r], [6.5, 16.5, r]]) / r, atol=0.3)
    np.testing.assert_array_equal(combined.confidence, find_spot(crops).confidence)

    faithful = detect_views(find_spot, crops, CROP_VIEWS)
    np.testing.assert_allclose(faithful.uv[:, 0], [[50.0, 60.0], [70.0, 80.0]], atol=0.05)
    np.testing.assert_allclose(faithful.xyz[:, 0], np.array([[-13.5, -3.5, r], [6.5, 16.5, r]]) / r, atol=0.05)


def test_one_view_is_the_crop_alone():
    crops = np.stack([spot_crop(20.0, 100.0)])
    alone = detect_views(find_spot, crops, CROP_VIEWS[:1])
    direct = find_spot(crops)
    for key in ("uv", "xyz", "confidence"):
        np.testing.assert_array_equal(getattr(alone, key), getattr(direct, key))


def test_a_left_hands_mirrored_crop_is_read_through_the_views_and_mirrored_back():
    crops = np.stack([spot_crop(30.0, 70.0)])
    detect = partial(detect_views, find_spot, views=CROP_VIEWS)
    found = _run_detnet(detect, crops, True, StageTimes())
    np.testing.assert_allclose(found.uv[0, 0], [30.0, 70.0], atol=0.3)
    np.testing.assert_allclose(
        found.xyz[0, 0], [(30.0 - CROP_CENTRE) / SPOT_RADIUS, (70.0 - CROP_CENTRE) / SPOT_RADIUS, 1.0], atol=0.3
    )
