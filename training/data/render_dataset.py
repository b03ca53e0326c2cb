"""DetNet batches from rendered shards (``training.render.render_data``) composited over backgrounds, with augmentation.

A sample is one rendered image: the crop its ``CropFraming`` gives (``addon.core.crop_framing``; by default the
square the tracker crops for the 128 px variants: 1.3 × the larger side of the 2D joint box, about the box's
centre, unturned) is resampled to the crop with ``cv2.warpAffine`` (bilinear, transparent outside the render) and
composited over a crop of a ``BackgroundPool``; the joints follow the same affine map. With an ``AugmentConfig``
the crop is also turned in the image plane (from the framing's own turn: none, or upright) and its centre and side
jittered, then occluders, colour changes, blur, noise and JPEG re-encoding are applied, each with its own
probability.

Turning the crop by θ (crop = s · R(θ) · image + t, ``R`` the 2×2 rotation in pixel axes, u right, v down) is the
image of the scene turned about the camera's optical axis by the same ``R`` acting on camera (x, y): for a pinhole,
u − c = f · (x, y) / z, so projecting ``R_z · xyz`` gives ``R · (u − c)``. The 3D label is therefore
``normalize_joints(xyz) · R_zᵀ`` with ``R_z = diag(R, 1)``; away from the principal point this holds up to the
small perspective change that any off-centre crop has. Crops are never mirrored: that would make the right hand
a left one.

With ``negative_fraction`` > 0, that share of a batch's samples are background crops with no hand (under
augmentation, occluder shapes and colour changes with their usual probabilities; every joint not ``visible``):
their heatmap targets are zero everywhere and the 3D terms drop out, so DetNet learns low confidence where there
is no hand, which the tracker's first-frame search compares across candidate boxes (a deviation from the paper,
whose crops always hold a hand).

Only complete shards (those with ``labels.npz``) are used. A render may still be adding shards: ``batch``
re-scans the folders every ``RESCAN_EVERY`` calls (a directory listing; images already found keep their
numbers, new shards are appended), and ``refresh`` does so on demand. Images are decoded on the first sample
of their shard and kept in memory as premultiplied RGBA uint8 (about 65 kB per 128×128 image, 200 kB at 224).
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from addon.core import kinematics
from addon.core.crop_framing import CropFraming, crop_matrix, joint_square, turn_matrix
from addon.core.skeleton import NUM_JOINTS

from ..render.pack_renders import PACKED_SUFFIX
from .backgrounds import BackgroundPool

log = logging.getLogger(__name__)

RESCAN_EVERY = 200
"""``batch`` calls between scans of the data folders for newly completed shards."""
BOX_MARGIN = CropFraming().box_scale
"""Crop side over the larger side of the 2D joint box of the 128 px variants, as the tracker crops for them."""
LABEL_FIELDS = ("uv", "xyz", "visible")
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


class _Shard:
    """One complete shard: its labels, and its images once decoded."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        labels_path = folder / "labels.npz"
        with np.load(labels_path) as labels:
            missing = [name for name in LABEL_FIELDS if name not in labels]
            if missing:
                raise ValueError(f"{labels_path}: missing fields {', '.join(missing)}")
            self.uv = labels["uv"].astype(np.float64)
            self.xyz = labels["xyz"].astype(np.float64)
            self.visible = labels["visible"].astype(bool)
        count = len(self.uv)
        if self.uv.shape != (count, NUM_JOINTS, 2) or self.xyz.shape != (count, NUM_JOINTS, 3):
            raise ValueError(f"{labels_path}: uv {self.uv.shape} / xyz {self.xyz.shape}, expected (n, 21, 2/3)")
        packed = (folder / f"00000{PACKED_SUFFIX}").is_file()
        self.suffix = PACKED_SUFFIX if packed else ".png"
        self._images: np.ndarray | None = None
        self._labels: dict[str, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.uv)

    def labels(self) -> dict[str, np.ndarray]:
        """Every array of ``labels.npz`` as stored (``(n, ...)`` per image), read on the first call."""
        if self._labels is None:
            with np.load(self.folder / "labels.npz", allow_pickle=False) as labels:
                self._labels = {name: labels[name] for name in labels.files}
        return self._labels

    def images(self) -> np.ndarray:
        """``(n, H, W, 4)`` uint8 premultiplied RGBA, decoded on the first call."""
        if self._images is None:
            paths = [self.folder / f"{k:05d}{self.suffix}" for k in range(len(self))]
            self._images = np.stack([_read_render(path) for path in paths])
        return self._images


def _read_render(path: Path) -> np.ndarray:
    """``(H, W, 4)`` uint8 RGBA with colour premultiplied by alpha (so bilinear resampling keeps edges clean)."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"{path}: not a readable image")
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGRA)
    elif image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2BGRA)
    rgba = cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA).astype(np.uint16)
    rgba[..., :3] = (rgba[..., :3] * rgba[..., 3:] + 127) // 255
    return rgba.astype(np.uint8)


class RenderedHandDataset:
    """Samples and batches in DetNet's batch format (``training.data.detnet_data``) from rendered shards.

    Args:
        data_dirs: render folders (``DIR/shard_XXXXX/labels.npz``, ``…/<k:05d>.png``, or ``.webp`` where
            ``training.render.pack_renders`` packed them); each needs a complete shard.
        backgrounds: where the backgrounds come from.
        augment: training augmentation; ``None`` gives the evaluation crop (exactly the framing, no changes).
        fraction_2d_only: fraction of samples whose 3D labels are withheld (``has_3d`` false, ``xyz`` zeros).
        negative_fraction: fraction of a batch's samples that are background crops without a hand
            (``background_sample``).
        framing: the crop's size, margin and turn (the model's input).

    Raises:
        FileNotFoundError: a folder does not exist; ValueError: a folder has no complete shard.
    """

    def __init__(
        self,
        data_dirs: Sequence[Path],
        backgrounds: BackgroundPool,
        augment: AugmentConfig | None = AugmentConfig(),  # noqa: B008 (frozen, so a shared default is safe)
        fraction_2d_only: float = 0.0,
        negative_fraction: float = 0.0,
        framing: CropFraming = CropFraming(),  # noqa: B008 (frozen, so a shared default is safe)
    ) -> None:
        self.data_dirs = [Path(folder) for folder in data_dirs]
        if not self.data_dirs:
            raise ValueError("no rendered-data folder given")
        for folder in self.data_dirs:
            if not folder.is_dir():
                raise FileNotFoundError(f"{folder}: no such rendered-data folder")
        self.backgrounds = backgrounds
        self.augment = augment
        self.fraction_2d_only = fraction_2d_only
        self.negative_fraction = negative_fraction
        self.framing = framing
        self._shards: list[_Shard] = []
        self._starts = np.zeros(1, dtype=np.int64)
        self._batches = 0
        self.refresh()
        for folder in self.data_dirs:
            if not any(shard.folder.parent == folder for shard in self._shards):
                raise ValueError(f"{folder}: no complete shard (shard_*/labels.npz) yet")
        self._images_at_start = len(self)

    def refresh(self) -> int:
        """Pick up shards completed since the last scan; returns the number of images added."""
        known = {shard.folder for shard in self._shards}
        added = 0
        for folder in self.data_dirs:
            for labels in sorted(folder.glob("shard_*/labels.npz")):
                if labels.parent not in known:
                    shard = _Shard(labels.parent)
                    self._shards.append(shard)
                    added += len(shard)
        if added:
            self._starts = np.cumsum([0] + [len(shard) for shard in self._shards])
            log.info("rendered data: %d images in %d shards (+%d)", len(self), len(self._shards), added)
        return added

    def __len__(self) -> int:
        return int(self._starts[-1])

    def description(self) -> dict[str, Any]:
        """What the run trains on, for the checkpoint. ``images`` is the count when the dataset was built (it grows
        while a render continues; a resumed run keeps its first description and does not compare it)."""
        return {
            "dataset": "rendered",
            "dirs": [{"path": str(folder), **_manifest_settings(folder)} for folder in self.data_dirs],
            "images": self._images_at_start,
            "backgrounds": self.backgrounds.licences(),
            "procedural_backgrounds": self.backgrounds.procedural_fraction,
            "augment": None if self.augment is None else dataclasses.asdict(self.augment),
            "fraction_2d_only": self.fraction_2d_only,
            "negative_fraction": self.negative_fraction,
            "framing": dataclasses.asdict(self.framing),
        }

    def batch(self, generator: np.random.Generator, batch_size: int) -> dict[str, torch.Tensor]:
        """``batch_size`` samples at random indices drawn from ``generator``, stacked as tensors."""
        self._batches += 1
        if self._batches % RESCAN_EVERY == 0:
            self.refresh()
        indices = generator.integers(len(self), size=batch_size)
        # Drawn only when used, so that batches without negatives are those of earlier runs (resumes replay them).
        negative = (
            generator.random(batch_size) < self.negative_fraction
            if self.negative_fraction > 0.0
            else np.zeros(batch_size, dtype=bool)
        )
        samples = [
            self.background_sample(generator) if without_hand else self.sample(int(index), generator)
            for index, without_hand in zip(indices, negative, strict=True)
        ]
        return {key: torch.from_numpy(np.stack([sample[key] for sample in samples])) for key in samples[0]}

    def sample(self, index: int, generator: np.random.Generator) -> dict[str, np.ndarray]:
        """Image ``index`` as one sample of DetNet's batch format, without the batch axis.

        Returns:
            ``images`` (S, S, 3) uint8 RGB (S the framing's size); ``uv`` (21, 2) float32 crop pixels; ``xyz``
            (21, 3) float32 DetNet frame (turned with the crop; zeros unless ``has_3d``); ``visible`` (21,) bool,
            inside the crop; ``has_3d`` () bool; ``bone_m`` () float32, the wrist → middle-MCP length in metres;
            ``occluded`` (21,) bool, hidden in the render's self-occlusion label (or under a drawn occluder).
        """
        shard, k = self._locate(index)
        uv, xyz = shard.uv[k], shard.xyz[k]
        size = self.framing.size
        rotation, matrix = crop_transform(uv, generator, self.augment, self.framing)
        crop_uv = uv @ matrix[:, :2].T + matrix[:, 2]
        render = cv2.warpAffine(
            shard.images()[k],
            matrix,
            (size, size),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(0, 0, 0, 0),
        )
        image = composite_premultiplied(render, self.backgrounds.crop(generator, size))
        occluded = ~shard.visible[k]
        if self.augment is not None:
            image, covered = self._occlude(image, crop_uv, generator, self.augment)
            occluded = occluded | covered
            image = photometric(image, generator, self.augment)
        else:
            image = np.clip(image + 0.5, 0.0, 255.0).astype(np.uint8)
        has_3d = generator.random() >= self.fraction_2d_only
        about_optical_axis = np.eye(3)
        about_optical_axis[:2, :2] = rotation
        turned = kinematics.normalize_joints(xyz) @ about_optical_axis.T
        return {
            "images": image,
            "uv": crop_uv.astype(np.float32),
            "xyz": (turned if has_3d else np.zeros_like(turned)).astype(np.float32),
            "visible": ((crop_uv >= -0.5) & (crop_uv <= size - 0.5)).all(axis=-1),
            "has_3d": np.array(has_3d),
            "bone_m": np.array(kinematics.reference_length(xyz), dtype=np.float32),
            "occluded": occluded,
        }

    def background_sample(self, generator: np.random.Generator) -> dict[str, np.ndarray]:
        """A sample without a hand, in ``sample``'s format: a background crop with (under ``augment``, each by its
        probability) occluder shapes and the photometric changes; ``visible`` and ``has_3d`` false, ``uv`` a crop
        side outside the crop, ``xyz`` zeros, ``bone_m`` NaN (there is no hand to measure), ``occluded`` false."""
        size = self.framing.size
        image = self.backgrounds.crop(generator, size).astype(np.float32)
        if self.augment is not None:
            clutter_at = generator.uniform(0.0, size, (NUM_JOINTS, 2))
            image, _ = self._occlude(image, clutter_at, generator, self.augment)
            image = photometric(image, generator, self.augment)
        else:
            image = np.clip(image + 0.5, 0.0, 255.0).astype(np.uint8)
        return {
            "images": image,
            "uv": np.full((NUM_JOINTS, 2), -size, dtype=np.float32),
            "xyz": np.zeros((NUM_JOINTS, 3), dtype=np.float32),
            "visible": np.zeros(NUM_JOINTS, dtype=bool),
            "has_3d": np.array(False),
            "bone_m": np.array(np.nan, dtype=np.float32),
            "occluded": np.zeros(NUM_JOINTS, dtype=bool),
        }

    def labels(self, index: int) -> dict[str, np.ndarray]:
        """The raw labels of image ``index``: row ``k`` of every array in its shard's ``labels.npz``, unchanged
        (``training.render.render_data``'s fields as far as the shard has them: ``uv`` ``(21, 2)``, ``xyz`` ``(21, 3)``
        camera metres, ``visible``, ``beta`` ``(10,)``, ``quat_global`` ``(21, 4)``, ``intrinsics``, ``tone``, …),
        before any crop, turn or normalisation."""
        shard, k = self._locate(index)
        return {name: values[k] for name, values in shard.labels().items()}

    def _locate(self, index: int) -> tuple[_Shard, int]:
        """The shard of image ``index`` and the image's row in it."""
        if not 0 <= index < len(self):
            raise IndexError(f"image {index} of {len(self)}")
        shard_number = int(np.searchsorted(self._starts, index, side="right")) - 1
        return self._shards[shard_number], index - int(self._starts[shard_number])

    def _occlude(
        self, image: np.ndarray, uv: np.ndarray, generator: np.random.Generator, config: AugmentConfig
    ) -> tuple[np.ndarray, np.ndarray]:
        """Maybe draw occluders over the hand (``AugmentConfig.occluder_probability``).

        Args:
            image: ``(S, S, 3)`` float32 RGB; uv: ``(21, 2)`` crop pixels.

        Returns:
            The image and ``(21,)`` bool: the joint lies under an occluder.
        """
        covered = np.zeros(NUM_JOINTS, dtype=bool)
        if generator.random() >= config.occluder_probability:
            return image, covered
        size = image.shape[0]
        for _ in range(int(generator.integers(1, config.max_occluders + 1))):
            mask = occluder_mask(uv[int(generator.integers(NUM_JOINTS))], generator, config.occluder_size, size)
            if generator.random() < 0.5:
                fill = self.backgrounds.crop(generator, size).astype(np.float32)
            else:
                fill = np.broadcast_to(generator.uniform(0.0, 255.0, 3).astype(np.float32), image.shape)
            alpha = mask[..., None]
            image = image * (1.0 - alpha) + fill * alpha
            pixel = np.clip(np.round(uv).astype(int), 0, size - 1)
            inside = ((uv >= -0.5) & (uv <= size - 0.5)).all(axis=-1)
            covered |= inside & (mask[pixel[:, 1], pixel[:, 0]] > 0.5)
        return image, covered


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


def composite_premultiplied(render: np.ndarray, background: np.ndarray) -> np.ndarray:
    """``(H, W, 4)`` uint8 premultiplied RGBA over ``(H, W, 3)`` uint8 RGB → ``(H, W, 3)`` float32 in [0, 255]."""
    transparency = cv2.cvtColor(255 - render[..., 3], cv2.COLOR_GRAY2RGB)
    behind = cv2.multiply(background, transparency, scale=1.0 / 255.0, dtype=cv2.CV_32F)
    return cv2.add(behind, render[..., :3], dtype=cv2.CV_32F)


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


def render_split(folder: Path) -> str | None:
    """The split ``folder`` was rendered as (``render_data --split``: ``"train"``, ``"test"``; ``None``: unknown)."""
    return _manifest_settings(folder).get("split")


def _manifest_settings(folder: Path) -> dict[str, Any]:
    """The render settings of ``folder/manifest.json`` that do not change as shards are added (empty if absent)."""
    path = folder / "manifest.json"
    if not path.is_file():
        return {}
    manifest = json.loads(path.read_text())
    return {key: value for key, value in manifest.items() if key not in ("shards", "count")}
