"""How a training crop is cut and changed: the crop's affine map, and the changes an ``AugmentConfig`` draws.

``crop_transform`` maps image pixels to the crop a ``CropFraming`` gives about the 2D joints, turned and jittered
under augmentation (``render_dataset`` and ``hand_datasets`` cut every crop with it); ``occluder_mask`` draws the
shapes put over a hand, and ``photometric`` the colour jitter (``colour_transform``), blur, noise and JPEG
re-encoding, each with its probability. Everything is deterministic given the ``np.random.Generator``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from addon.core.crop_framing import CropFraming, crop_matrix, joint_square, turn_matrix

_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)


@dataclass(frozen=True)
class AugmentConfig:
    """Training-time changes to a sample, each applied with its probability (saved in the data description).

    Attributes:
        rotation_probability: turn the crop in the image plane, uniformly within ±``rotation_deg`` of the framing's
            own turn.
        jitter_probability: shift the crop centre by up to ±``centre_jitter`` of the side on each axis and scale
            the side by a log-uniform factor within [1 / (1 + ``scale_jitter``), 1 + ``scale_jitter``]
            (joints may leave the crop; they are then not ``visible``).
        occluder_probability: draw 1 to ``max_occluders`` shapes (filled polygons or ellipses, solid or textured
            with another background crop) over joints of the hand, each ``occluder_size`` of the crop side across.
        colour_probability: jitter brightness (gain within ±``brightness``), contrast and saturation (blend with
            the mean grey or the pixel's grey, ±``contrast``, ±``saturation``) and hue (a turn about the grey axis
            within ±``hue`` of a full turn).
        blur_probability: Gaussian blur of σ within ``blur_sigma`` crop pixels.
        noise_probability: pixel noise (uniform) of standard deviation within ``noise_std`` (8-bit units).
        jpeg_probability: JPEG re-encoding at a quality within ``jpeg_quality``.
    """

    rotation_probability: float = 0.5
    rotation_deg: float = 180.0
    jitter_probability: float = 0.9
    centre_jitter: float = 0.1
    scale_jitter: float = 0.15
    occluder_probability: float = 0.3
    max_occluders: int = 2
    occluder_size: tuple[float, float] = (0.15, 0.45)
    colour_probability: float = 0.8
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    hue: float = 0.05
    blur_probability: float = 0.2
    blur_sigma: tuple[float, float] = (0.3, 1.5)
    noise_probability: float = 0.3
    noise_std: tuple[float, float] = (2.0, 10.0)
    jpeg_probability: float = 0.3
    jpeg_quality: tuple[int, int] = (30, 90)


UPRIGHT_AUGMENT = AugmentConfig(rotation_probability=1.0, rotation_deg=30.0)
"""The augmentation of upright crops: every crop turned by up to ±30° from upright, as the tracker's turn is off
when the hand turns between frames or the detector's palm keypoints miss; the rest as ``AugmentConfig``'s."""


def crop_transform(
    uv: np.ndarray,
    generator: np.random.Generator,
    augment: AugmentConfig | None,
    framing: CropFraming = CropFraming(),  # noqa: B008 (frozen, so a shared default is safe)
) -> tuple[np.ndarray, np.ndarray]:
    """The in-plane rotation ``R`` ``(2, 2)`` and the ``(2, 3)`` affine map image pixels → crop pixels.

    The crop is ``framing``'s square about the joints ``uv`` ``(21, 2)`` (``crop_framing.joint_square``), turned by
    the framing's own angle (0, or upright) plus, under ``augment``, a random turn, then jittered: centre and side
    of the turned joints' box ``c`` and ``a``, crop = (S / a) R (p − c) + (S − 1) / 2 for crop side S, so the box's
    edges land on the crop's outer pixel edges, −0.5 and S − 0.5.
    """
    angle = framing.angle(uv)
    if augment is not None and generator.random() < augment.rotation_probability:
        angle += np.radians(generator.uniform(-augment.rotation_deg, augment.rotation_deg))
    centre, side = joint_square(uv, framing.box_scale, angle)
    side = max(side, 1.0)
    if augment is not None and generator.random() < augment.jitter_probability:
        side *= float(np.exp(generator.uniform(-1.0, 1.0) * np.log1p(augment.scale_jitter)))
        shift = generator.uniform(-1.0, 1.0, 2) * augment.centre_jitter * side
        centre = centre + turn_matrix(angle).T @ shift  # along the turned crop's axes
    matrix = crop_matrix(centre, side, angle, framing.size)
    return matrix[:, :2] * (side / framing.size), matrix


def occluder_mask(
    centre: np.ndarray, generator: np.random.Generator, size: tuple[float, float], crop_size: int = 128
) -> np.ndarray:
    """``(crop_size, crop_size)`` float32 coverage in [0, 1] (anti-aliased edge) of an ellipse or a 3–7 sided polygon
    about ``centre`` ``(2,)`` (crop pixels, jittered by a quarter of its size), ``size`` of the crop side across."""
    radius = 0.5 * crop_size * generator.uniform(*size)
    centre = centre + generator.uniform(-0.25, 0.25, 2) * radius
    mask = np.zeros((crop_size, crop_size), dtype=np.uint8)
    shift = 4  # cv2 drawing takes fixed-point coordinates with this many fractional bits
    if generator.random() < 0.5:
        axes = (radius * generator.uniform(0.4, 1.0, 2) * 2**shift).round().astype(int)
        point = (centre * 2**shift).round().astype(int)
        angle = float(generator.uniform(0.0, 180.0))
        cv2.ellipse(mask, tuple(point), tuple(axes), angle, 0.0, 360.0, 255, -1, cv2.LINE_AA, shift)
    else:
        corners = int(generator.integers(3, 8))
        angles = np.sort(generator.uniform(0.0, 2.0 * np.pi, corners))
        radii = radius * generator.uniform(0.5, 1.0, corners)
        points = centre + radii[:, None] * np.stack((np.cos(angles), np.sin(angles)), axis=1)
        cv2.fillPoly(mask, [(points * 2**shift).round().astype(np.int32)], 255, cv2.LINE_AA, shift)
    return mask.astype(np.float32) * (1.0 / 255.0)


def photometric(image: np.ndarray, generator: np.random.Generator, config: AugmentConfig) -> np.ndarray:
    """Colour jitter, blur, noise and JPEG re-encoding (each by its probability) of a ``(H, W, 3)`` float32 RGB
    image in [0, 255] → uint8 RGB."""
    if generator.random() < config.colour_probability:
        matrix, offset = colour_transform(image, generator, config)
        image = cv2.transform(image, np.concatenate((matrix, offset[:, None]), axis=1))
    if generator.random() < config.blur_probability:
        image = cv2.GaussianBlur(image, (0, 0), float(generator.uniform(*config.blur_sigma)))
    if generator.random() < config.noise_probability:
        # Uniform noise of the drawn standard deviation: a quarter of the cost of Gaussian noise, and as good here.
        std = float(generator.uniform(*config.noise_std))
        image = image + (std * np.sqrt(12.0)) * (generator.random(image.shape, dtype=np.float32) - 0.5)
    image = np.clip(image + 0.5, 0.0, 255.0).astype(np.uint8)
    if generator.random() < config.jpeg_probability:
        quality = int(generator.integers(config.jpeg_quality[0], config.jpeg_quality[1] + 1))
        _, encoded = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
        image = np.ascontiguousarray(cv2.imdecode(encoded, cv2.IMREAD_COLOR)[..., ::-1])
    return image


def colour_transform(
    image: np.ndarray, generator: np.random.Generator, config: AugmentConfig
) -> tuple[np.ndarray, np.ndarray]:
    """One linear colour map ``x ↦ M x + o`` (``(3, 3)``, ``(3,)`` float32) for RGB pixels x: hue turn H about the
    grey axis, saturation S = s·I + (1 − s)·1·lumaᵀ, contrast about the image's mean grey m, then brightness b:
    ``M x + o = b (c S H x + (1 − c) m)``."""
    hue = 2.0 * np.pi * generator.uniform(-config.hue, config.hue)
    grey_axis = np.full(3, 1.0 / np.sqrt(3.0))
    cross = np.cross(np.eye(3), grey_axis)  # cross @ x = grey_axis × x
    turn = np.cos(hue) * np.eye(3) + (1.0 - np.cos(hue)) * np.outer(grey_axis, grey_axis) + np.sin(hue) * cross
    saturation = 1.0 + generator.uniform(-config.saturation, config.saturation)
    desaturate = saturation * np.eye(3) + (1.0 - saturation) * np.outer(np.ones(3), _LUMA)
    contrast = 1.0 + generator.uniform(-config.contrast, config.contrast)
    brightness = 1.0 + generator.uniform(-config.brightness, config.brightness)
    mean_grey = float(np.dot(cv2.mean(image)[:3], _LUMA))
    matrix = brightness * contrast * desaturate @ turn
    offset = np.full(3, brightness * (1.0 - contrast) * mean_grey)
    return matrix.astype(np.float32), offset.astype(np.float32)
