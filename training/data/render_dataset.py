"""DetNet batches from rendered shards (``training.render.render_data``) composited over backgrounds, with augmentation.

A sample is one rendered image: the crop its ``CropFraming`` gives (``addon.core.crop_framing``; by default the
square the tracker crops for the 128 px variants: 1.3 × the larger side of the 2D joint box, about the box's
centre, unturned) is resampled to the crop with ``cv2.warpAffine`` (bilinear, transparent outside the render) and
composited over a crop of a ``BackgroundPool``; the joints follow the same affine map. With an ``AugmentConfig``
(``augment``) the crop is also turned in the image plane (from the framing's own turn: none, or upright) and its centre
and side jittered, then occluders, colour changes, blur, noise and JPEG re-encoding are applied, each with its own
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
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from addon.core import kinematics
from addon.core.crop_framing import CropFraming
from addon.core.skeleton import NUM_JOINTS

from ..render.pack_renders import PACKED_SUFFIX
from .augment import AugmentConfig, crop_transform, occluder_mask, photometric
from .backgrounds import BackgroundPool

log = logging.getLogger(__name__)

RESCAN_EVERY = 200
"""``batch`` calls between scans of the data folders for newly completed shards."""
BOX_MARGIN = CropFraming().box_scale
"""Crop side over the larger side of the 2D joint box of the 128 px variants, as the tracker crops for them."""
LABEL_FIELDS = ("uv", "xyz", "visible")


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


def composite_premultiplied(render: np.ndarray, background: np.ndarray) -> np.ndarray:
    """``(H, W, 4)`` uint8 premultiplied RGBA over ``(H, W, 3)`` uint8 RGB → ``(H, W, 3)`` float32 in [0, 255]."""
    transparency = cv2.cvtColor(255 - render[..., 3], cv2.COLOR_GRAY2RGB)
    behind = cv2.multiply(background, transparency, scale=1.0 / 255.0, dtype=cv2.CV_32F)
    return cv2.add(behind, render[..., :3], dtype=cv2.CV_32F)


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
