"""Test-time views: DetNet on a crop and on turned, zoomed copies of it, the answers mapped back and combined.

A view turns the S × S crop about its centre (crop pixel (S − 1) / 2: 111.5 for 224 px) by ``angle_degrees`` and
zooms it by ``zoom``; the copy's corners, which come from outside the crop, reflect its edges
(``cv2.BORDER_REFLECT_101``: black corners cost more accuracy than the views gain). Every view's uv is mapped back
through the inverse transform, and its xyz, whose x and y are the crop's u and v axes (camera axes, OpenCV: x right,
y down), is turned back about the camera's z. The combined answer is the per-coordinate median over the views of uv and
of xyz: one view that loses a joint moves it less than a mean would. Confidence is the first view's, the
crop itself in ``CROP_VIEWS``, so the tracker's thresholds keep the meaning they were set with.

``CROP_VIEWS`` (the crop, then ±10° and ±20° turns zoomed 1.1×): the median and the reflected corners were picked
in a first look at turns alone on the held-out renders (seed 1), the zoom and the five views on 768 renders of a
validation seed (7), and the choice was then measured once on seed 1, with the renders-only DetNet:
``assets/models/HISTORY.md``, "Test-time views".
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .runners import Detections


@dataclass(frozen=True)
class CropView:
    """A turn by ``angle_degrees`` (positive: counter-clockwise on screen) and a zoom about the crop's centre."""

    angle_degrees: float
    zoom: float = 1.0

    def matrix(self, size: int) -> np.ndarray:
        """``(2, 3)`` affine map of an S-pixel crop's pixels (S = ``size``) into the view's pixels
        (``cv2.getRotationMatrix2D``'s matrix about the crop's centre)."""
        angle = np.radians(self.angle_degrees)
        turn = self.zoom * np.array([[np.cos(angle), np.sin(angle)], [-np.sin(angle), np.cos(angle)]])
        centre = np.full(2, (size - 1) / 2.0)
        return np.column_stack((turn, centre - turn @ centre))

    def warp(self, crops: np.ndarray) -> np.ndarray:
        """``(N, S, S, 3)`` uint8 crops → the same crops as this view sees them."""
        import cv2  # imported here so that the command line starts without OpenCV

        matrix = self.matrix(crops.shape[1])
        size = crops.shape[2], crops.shape[1]
        return np.stack(
            [
                cv2.warpAffine(crop, matrix, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
                for crop in crops
            ]
        )

    def uv_back(self, uv: np.ndarray, size: int) -> np.ndarray:
        """``(..., 2)`` view pixels of an S-pixel crop → crop pixels (the inverse of ``matrix(size)``)."""
        matrix = self.matrix(size)
        return (np.asarray(uv, np.float64) - matrix[:, 2]) @ np.linalg.inv(matrix[:, :2]).T

    def xyz_back(self, xyz: np.ndarray) -> np.ndarray:
        """``(..., 3)`` camera-axis joints seen in the view → the crop's camera axes (turned back about z)."""
        turn = self.matrix(1)[:, :2] / self.zoom
        back = np.array(xyz, np.float64)
        back[..., :2] = back[..., :2] @ turn
        return back


CROP_VIEWS: tuple[CropView, ...] = (
    CropView(0.0),
    CropView(10.0, 1.1),
    CropView(-10.0, 1.1),
    CropView(20.0, 1.1),
    CropView(-20.0, 1.1),
)
"""The views of ``detect_views``, the crop itself first; ``CROP_VIEWS[:n]`` for ``n`` views (1, 3 or 5)."""

CROP_VIEW_COUNTS: tuple[int, ...] = (1, 3, 5)
"""The numbers of views a capture may use (symmetric turns)."""

DEFAULT_CROP_VIEWS = 1
"""A capture's views unless it asks for others: the crop alone. Five views read 768 held-out renders a little better
(shipped float DetNet, PCK@0.1 83.9 against 82.7 %, 3D AUC 0.857 against 0.848) and the one-hand sample worse
(6.13 against 5.76 px mean 2D error), for five times DetNet's time: the default is the one that lets a capture keep
ahead of MediaPipe Hands (model card, "Speed"); ``--crop-views 5`` where time does not matter."""


def detect_views(
    detect: Callable[[np.ndarray], Detections], crops: np.ndarray, views: tuple[CropView, ...] = CROP_VIEWS
) -> Detections:
    """DetNet's combined answer over ``views`` of each of ``(N, S, S, 3)`` uint8 crops (module docstring).

    All ``N × len(views)`` copies go to ``detect`` in one call. Returns uv ``(N, 21, 2)`` crop pixels and xyz
    ``(N, 21, 3)`` as float64 (with the crop alone, ``detect``'s own answer), and the first view's ``(N, 21)``
    confidence, presence and handedness.
    """
    crops = np.asarray(crops)
    if len(crops) == 0 or (len(views) == 1 and views[0] == CropView(0.0)):
        return detect(crops)
    count, size = len(crops), crops.shape[1]
    found = detect(np.concatenate([view.warp(crops) for view in views]))
    uv = np.stack([view.uv_back(found.uv[k * count : (k + 1) * count], size) for k, view in enumerate(views)])
    xyz = np.stack([view.xyz_back(found.xyz[k * count : (k + 1) * count]) for k, view in enumerate(views)])
    first = [None if values is None else values[:count] for values in (found.presence, found.handedness)]
    return Detections(np.median(uv, axis=0), np.median(xyz, axis=0), found.confidence[:count], *first)
