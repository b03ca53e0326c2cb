"""Square hand crops: the box geometry, its pixel mapping, and the tracker that moves it from frame to frame.

Pixel coordinates put pixel centres at integers (pixel ``i`` covers ``[i − ½, i + ½)``), in the original frame
and in the 128 × 128 crop alike, as DetNet's uv does. A ``CropBox`` is integer-aligned: it covers the original
pixels ``left … left + size − 1`` and ``top … top + size − 1``, so crop pixel ``u`` maps to::

    x = left − ½ + (u + ½) · size / 128

(the same centre-to-centre rule ``cv2.resize`` samples by). Parts of the box outside the frame are padded
with black.

The tracker (``HandTracker``) crops each frame around the previous frame's joints: the square 1.3 × the 2D
joint box, smoothed over time. It starts from the user's box or a search of the first frame (overlapping boxes
at a few scales; the most confident few are cropped again around the joints DetNet found in them, and the most
confident crop of all wins) and searches again after a few low-confidence frames, backing off while the hand
stays lost (out of view) so that a lost hand does not multiply the work. A search once the hand has been seen
(tracked, or boxed by the user) tries the boxes around where it was last seen first, and the whole-frame grid
only if neither they nor their joint re-crops are confident.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

CROP_SIZE = 128
"""Side of DetNet's input crop, pixels."""


@dataclass(frozen=True)
class CropBox:
    """A square region of the original frame, integer-aligned, possibly reaching outside it.

    Attributes:
        left, top: the first covered column and row, pixels (may be negative).
        size: side, pixels (≥ 1).
    """

    left: int
    top: int
    size: int

    @classmethod
    def around(cls, centre_x: float, centre_y: float, size: float) -> CropBox:
        """The integer-aligned box of side ``round(size)`` centred as closely as possible on the given point.

        Rounding is half-to-even, which is odd-symmetric, so the box around a mirrored point is the mirrored box.
        """
        side = max(1, round(size))
        return cls(round(centre_x - (side - 1) / 2), round(centre_y - (side - 1) / 2), side)

    @classmethod
    def full_frame(cls, image_size: tuple[int, int]) -> CropBox:
        """The smallest square holding the whole ``(width, height)`` frame, centred (padded on the short side)."""
        width, height = image_size
        side = max(width, height)
        return cls((width - side) // 2, (height - side) // 2, side)

    @property
    def centre(self) -> tuple[float, float]:
        """The box's centre in original pixels."""
        half = (self.size - 1) / 2
        return self.left + half, self.top + half

    @property
    def scale(self) -> float:
        """Original pixels per crop pixel."""
        return self.size / CROP_SIZE

    def to_frame(self, uv: np.ndarray) -> np.ndarray:
        """``(..., 2)`` crop pixels → original-frame pixels."""
        uv = np.asarray(uv, dtype=np.float64)
        origin = np.array([self.left, self.top], dtype=np.float64) - 0.5
        return origin + (uv + 0.5) * self.scale

    def from_frame(self, xy: np.ndarray) -> np.ndarray:
        """``(..., 2)`` original-frame pixels → crop pixels (the inverse of ``to_frame``)."""
        xy = np.asarray(xy, dtype=np.float64)
        origin = np.array([self.left, self.top], dtype=np.float64) - 0.5
        return (xy - origin) / self.scale - 0.5

    def extract(self, image: np.ndarray) -> np.ndarray:
        """The box's pixels of ``(H, W, 3)`` uint8 ``image`` resized to ``(128, 128, 3)`` uint8, black outside.

        Downscaling averages (``INTER_AREA``), upscaling interpolates linearly.
        """
        height, width = image.shape[:2]
        x0, y0 = max(self.left, 0), max(self.top, 0)
        x1, y1 = min(self.left + self.size, width), min(self.top + self.size, height)
        if x0 == self.left and y0 == self.top and x1 - x0 == self.size and y1 - y0 == self.size:
            region = image[y0:y1, x0:x1]
        else:
            region = np.zeros((self.size, self.size, image.shape[2]), dtype=image.dtype)
            if x1 > x0 and y1 > y0:
                region[y0 - self.top : y1 - self.top, x0 - self.left : x1 - self.left] = image[y0:y1, x0:x1]
        if self.size == CROP_SIZE:
            return np.ascontiguousarray(region)
        interpolation = cv2.INTER_AREA if self.size > CROP_SIZE else cv2.INTER_LINEAR
        return cv2.resize(region, (CROP_SIZE, CROP_SIZE), interpolation=interpolation)


def joint_box(uv: np.ndarray, scale: float, min_size: float) -> tuple[float, float, float]:
    """Centre and side of the square ``scale`` × the bounding box of ``(21, 2)`` frame pixels (side ≥ ``min_size``)."""
    low, high = np.min(uv, axis=0), np.max(uv, axis=0)
    centre = 0.5 * (low + high)
    side = max(float(np.max(high - low)) * scale, min_size)
    return float(centre[0]), float(centre[1]), side


def search_boxes(image_size: tuple[int, int], scales: tuple[float, ...]) -> list[CropBox]:
    """Candidate boxes of a search over a whole ``(width, height)`` frame.

    For each scale ``s``: squares of side ``s`` × the shorter side (``s ≥ 1``: the full-frame square), spread
    evenly from edge to edge (left-right symmetric) on the smallest grid whose neighbours are at most half a side
    apart, so that anything up to half a side across lies wholly inside one of them.
    """
    width, height = image_size
    boxes: list[CropBox] = []
    for scale in scales:
        if scale >= 1.0:
            boxes.append(CropBox.full_frame(image_size))
            continue
        side = max(1.0, scale * min(width, height))
        columns, rows = (math.ceil(max(extent - side, 0.0) / (side / 2)) + 1 for extent in (width, height))
        for y in np.linspace(side / 2, height - side / 2, rows) if rows > 1 else [height / 2]:
            for x in np.linspace(side / 2, width - side / 2, columns) if columns > 1 else [width / 2]:
                boxes.append(CropBox.around(x - 0.5, y - 0.5, side))
    return boxes


@dataclass(frozen=True)
class TrackerSettings:
    """How the crop follows the hand.

    Attributes:
        box_scale: crop side over the longer side of the previous frame's 2D joint box (the paper's 1.3).
        smoothing: weight of the new box against the previous one per frame (1: no smoothing); applied to the
            centre and, in log space, to the side.
        min_size: smallest crop side, pixels of the original frame.
        min_confidence: a frame whose mean joint confidence is below this counts as low.
        lost_after: consecutive low frames after which the tracker searches again.
        max_backoff: while searches keep failing, the wait between them doubles up to this many frames.
        search_scales: crop sides of a search as fractions of the shorter image side (≥ 1: the full frame).
        local_scales: the first candidates of a search once the hand has been seen: boxes around the last good box
            (or the user's start box), as multiples of its side.
        search_refinements: how many of each search stage's most confident boxes are cropped again around the
            joints found in them (``joint_crop``) before the most confident crop is chosen.
    """

    box_scale: float = 1.3
    smoothing: float = 0.6
    min_size: float = 32.0
    min_confidence: float = 0.3
    lost_after: int = 3
    max_backoff: int = 32
    search_scales: tuple[float, ...] = (1.0, 0.75, 0.5)
    local_scales: tuple[float, ...] = (1.0, 1.6)
    search_refinements: int = 3

    def __post_init__(self) -> None:
        if not self.search_scales:
            raise ValueError("TrackerSettings.search_scales: a search needs at least one scale")

    def found_hand(self, confidence: np.ndarray) -> np.ndarray:
        """Whether DetNet's ``(..., 21)`` confidence (its mean over the joints ≥ ``min_confidence``) says a hand is
        there: ``(...)`` bool."""
        return np.mean(confidence, axis=-1) >= self.min_confidence


class HandTracker:
    """The crop box of each frame, from the joints DetNet found in the previous one.

    Use per frame: if ``needs_search``, take the ``search_stages()`` in turn: run DetNet on every box of the stage
    and on the ``joint_crop`` of its ``search_refinements`` most confident answers, and stop once the most
    confident answer so far ``is_confident``; pass the most confident of all (box, joints, confidence) to
    ``update``. Else run it on ``box`` and pass the result to ``update``.
    """

    def __init__(
        self, image_size: tuple[int, int], settings: TrackerSettings | None = None, start: CropBox | None = None
    ) -> None:
        """
        Args:
            image_size: ``(width, height)`` of the frames.
            settings: tracking parameters.
            start: the user's box for the first frame; ``None`` searches the first frame.
        """
        self.image_size = image_size
        self.settings = settings or TrackerSettings()
        self.box: CropBox = start or CropBox.full_frame(image_size)
        self.needs_search = start is None
        self._last_good: CropBox | None = start
        self._low_run = 0
        self._backoff = self.settings.lost_after

    def search_stages(self) -> list[list[CropBox]]:
        """The boxes of a search, in the order they are tried, each stage non-empty and no box twice: those around
        the last good box (``local_scales``; only once the hand has been seen), then the whole-frame grid
        (``search_scales``)."""
        local: list[CropBox] = []
        if self._last_good is not None:
            x, y = self._last_good.centre
            local = [CropBox.around(x, y, self._last_good.size * k) for k in self.settings.local_scales]
        local = list(dict.fromkeys(local))
        grid = [
            box for box in dict.fromkeys(search_boxes(self.image_size, self.settings.search_scales)) if box not in local
        ]
        return [stage for stage in (local, grid) if stage]

    def is_confident(self, confidence: np.ndarray) -> bool:
        """Whether ``(21,)`` DetNet confidence (mean ≥ ``min_confidence``) counts as the hand found."""
        return bool(self.settings.found_hand(confidence))

    def joint_crop(self, uv: np.ndarray) -> CropBox:
        """The unsmoothed box around ``(21, 2)`` joints in original-frame pixels: ``box_scale`` × their 2D box
        (side at least ``min_size``, at most twice the longer image side)."""
        return self._capped_box(*joint_box(uv, self.settings.box_scale, self.settings.min_size))

    def _capped_box(self, centre_x: float, centre_y: float, side: float) -> CropBox:
        """``CropBox.around`` with the side capped at twice the longer image side."""
        return CropBox.around(centre_x, centre_y, min(side, 2 * max(self.image_size)))

    def update(self, used: CropBox, uv: np.ndarray, confidence: np.ndarray, searched: bool = False) -> None:
        """Move the box for the next frame.

        Args:
            used: the box this frame was cropped with.
            uv: ``(21, 2)`` joints in original-frame pixels.
            confidence: ``(21,)`` DetNet confidence.
            searched: whether this frame's box came from a search (``search_stages``).
        """
        settings = self.settings
        confident = self.is_confident(confidence)
        if searched:
            self.needs_search = False
            self._backoff = settings.lost_after if confident else min(2 * self._backoff, settings.max_backoff)
        if not confident:
            # Keep the box where it was (or where the search put it) and search again once the run is long enough.
            self.box = used
            self._low_run = 0 if searched else self._low_run + 1
            self.needs_search = self._low_run >= self._backoff
            return
        self._low_run = 0
        centre_x, centre_y, side = joint_box(uv, settings.box_scale, settings.min_size)
        if not searched:
            previous_x, previous_y = used.centre
            weight = settings.smoothing
            centre_x = previous_x + weight * (centre_x - previous_x)
            centre_y = previous_y + weight * (centre_y - previous_y)
            side = math.exp(math.log(used.size) + weight * (math.log(side) - math.log(used.size)))
        self.box = self._capped_box(centre_x, centre_y, side)
        self._last_good = self.box
