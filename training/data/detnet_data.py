"""DetNet's batch format and a toy dataset of painted stick hands for smoke tests and CI.

A batch is a dict of tensors for ``N`` crops:

- ``images``: ``(N, S, S, 3)`` uint8 RGB (S the model's crop side: 128, or 224 for the MediaPipe-trunk variant);
- ``uv``: ``(N, 21, 2)`` float32 crop pixels (u right, v down, pixel centres at integers);
- ``xyz``: ``(N, 21, 3)`` float32 DetNet frame: camera axes, relative to the middle MCP, divided by the
  wrist → middle-MCP length (zeros where ``has_3d`` is false);
- ``visible``: ``(N, 21)`` bool, the 2D annotation is known and inside the crop;
- ``has_3d``: ``(N,)`` bool, the sample has 3D labels.

Joints are in DESIGN.md order. Rendered training images come later (Blender shards); until then the toy
hands below make the task learnable: random finger curls of the default hand model at a random shape β
and a uniformly random global rotation, seen through a pinhole camera, cropped to 1.3× the 2D joint box
(jittered), painted as depth-sorted, depth-shaded bones (one colour per finger) and joint discs over a
noisy background. Everything is deterministic given the ``np.random.Generator``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from addon.core import kinematics, rotations
from addon.core.hand_model import HandModel, default_hand_model
from addon.core.skeleton import FINGERS, JOINTS, NUM_JOINTS, PARENTS

_BONES = np.arange(1, NUM_JOINTS)
_FINGER_OF_JOINT = np.array([0 if joint.finger is None else FINGERS.index(joint.finger) + 1 for joint in JOINTS])
_CURLED_BONES = np.array([joint.index for joint in JOINTS if joint.segment >= 2])
"""Bones that turn about the joint at their start (MCP/PIP/DIP, thumb MCP/IP): segments 2–4; the palm
bones (segment 1) stay rigid."""
_SPREAD = np.array([JOINTS[bone].segment == 2 for bone in _CURLED_BONES])
"""Which of ``_CURLED_BONES`` also turn sideways: those starting at a finger's first joint (MCP, thumb CMC)."""
_FINGER_COLOURS = np.array(
    [[200, 200, 200], [230, 60, 60], [240, 200, 40], [60, 200, 80], [50, 120, 240], [200, 70, 220]], dtype=np.float64
)
"""RGB of the palm bones, then of each finger (thumb … little)."""


@dataclass(frozen=True)
class ToyHandConfig:
    """How the toy hands are posed, framed and painted (saved as the run's data description).

    Attributes:
        max_flexion_deg: largest curl of a finger joint towards the palm.
        max_abduction_deg: largest sideways turn of a finger joint.
        beta_std: standard deviation of the shape parameters β.
        depth_m: range of the hand's distance from the camera, metres.
        focal_px: focal length of the pinhole camera, pixels of the uncropped image.
        box_margin: crop side over the larger side of the 2D joint box.
        box_jitter: crop centre shift and side change, as a fraction of the side (can cut joints off).
        joint_radius_m: radius of the painted joint discs.
        bone_radius_m: half-width of the painted bones.
        noise_std: per-pixel background noise, 8-bit units.
        fraction_2d_only: fraction of samples whose 3D labels are withheld (``has_3d`` false), as for
            internet images with 2D keypoints only.
        crop_size: side of the crop, pixels (a multiple of 4).
    """

    max_flexion_deg: float = 90.0
    max_abduction_deg: float = 15.0
    beta_std: float = 1.0
    depth_m: tuple[float, float] = (0.3, 0.8)
    focal_px: float = 600.0
    box_margin: float = 1.3
    box_jitter: float = 0.08
    joint_radius_m: float = 0.007
    bone_radius_m: float = 0.005
    noise_std: float = 12.0
    fraction_2d_only: float = 0.25
    crop_size: int = 128


class ToyHandDataset:
    """Batches of toy hands in DetNet's batch format (see the module docstring)."""

    def __init__(self, config: ToyHandConfig | None = None, hand_model: HandModel | None = None) -> None:
        self.config = config or ToyHandConfig()
        self.hand_model = hand_model or default_hand_model()
        rest = self.hand_model.rest_joints()
        # Flexion axis of each curled bone: perpendicular to its rest direction and the dorsal +y of the
        # hand frame, oriented so that a positive angle turns the bone towards the palm (−y).
        directions = kinematics.bone_directions(rest)
        axes = np.cross(np.array([0.0, 1.0, 0.0]), directions)
        self._flexion_axes = axes / np.maximum(np.linalg.norm(axes, axis=-1, keepdims=True), 1e-12)

    def description(self) -> dict[str, Any]:
        """What the run was trained on, for the checkpoint."""
        return {"dataset": "toy", "hand_model": self.hand_model.source, **dataclasses.asdict(self.config)}

    def batch(self, generator: np.random.Generator, batch_size: int) -> dict[str, torch.Tensor]:
        """``batch_size`` fresh toy samples drawn from ``generator``."""
        joints = self.camera_joints(generator, batch_size)
        uv, pixels_per_metre = self.project_to_crop(joints, generator)
        images = np.stack(
            [self.paint(uv[i], joints[i, :, 2], pixels_per_metre[i], generator) for i in range(batch_size)]
        )
        visible = ((uv >= -0.5) & (uv <= self.config.crop_size - 0.5)).all(axis=-1)
        has_3d = generator.random(batch_size) >= self.config.fraction_2d_only
        xyz = np.where(has_3d[:, None, None], kinematics.normalize_joints(joints), 0.0)
        return {
            "images": torch.from_numpy(images),
            "uv": torch.from_numpy(uv.astype(np.float32)),
            "xyz": torch.from_numpy(xyz.astype(np.float32)),
            "visible": torch.from_numpy(visible),
            "has_3d": torch.from_numpy(has_3d),
        }

    def camera_joints(self, generator: np.random.Generator, batch_size: int) -> np.ndarray:
        """``(B, 21, 3)`` posed joints in camera space (OpenCV axes, metres), hand centred on the optical axis."""
        config = self.config
        beta = generator.normal(scale=config.beta_std, size=(batch_size, self.hand_model.num_betas))
        rest = self.hand_model.rest_joints(beta)
        # One curl per finger shared by its joints (fingers curl as a whole), jittered per joint.
        curl = generator.random((batch_size, len(FINGERS)))[:, _FINGER_OF_JOINT[_CURLED_BONES] - 1]
        flexion = np.radians(config.max_flexion_deg) * np.clip(
            curl + generator.normal(scale=0.15, size=curl.shape), -0.1, 1.0
        )
        abduction = np.radians(config.max_abduction_deg) * generator.uniform(-1.0, 1.0, size=curl.shape) * _SPREAD
        flex = rotations.from_axis_angle(self._flexion_axes[_CURLED_BONES] * flexion[..., None])
        turn = rotations.from_axis_angle(np.array([0.0, 1.0, 0.0]) * abduction[..., None])
        local = rotations.identity_quat((batch_size, NUM_JOINTS))
        local[:, _CURLED_BONES] = rotations.multiply(turn, flex)
        local[:, 0] = rotations.normalize(generator.normal(size=(batch_size, 4)))  # uniform global rotation
        joints = kinematics.forward_kinematics(kinematics.local_to_global(local), rest)
        depth = generator.uniform(*config.depth_m, size=(batch_size, 1, 1))
        return joints - joints.mean(axis=1, keepdims=True) + np.array([0.0, 0.0, 1.0]) * depth

    def project_to_crop(self, joints: np.ndarray, generator: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Pinhole projection into a jittered square crop of ``box_margin`` × the 2D joint box.

        Returns:
            ``(B, 21, 2)`` crop pixels, and ``(B, 21)`` crop pixels per metre at each joint's depth.
        """
        config = self.config
        batch_size = len(joints)
        image = config.focal_px * joints[..., :2] / joints[..., 2:]
        low, high = image.min(axis=1), image.max(axis=1)
        side = config.box_margin * (high - low).max(axis=1)
        side = side * (1.0 + generator.uniform(-1.0, 1.0, batch_size) * config.box_jitter)
        centre = 0.5 * (low + high) + generator.uniform(-1.0, 1.0, (batch_size, 2)) * config.box_jitter * side[:, None]
        scale = config.crop_size / side
        # The box's edges map to the crop's outer pixel edges, −0.5 and crop_size − 0.5.
        uv = (image - (centre - 0.5 * side[:, None])[:, None]) * scale[:, None, None] - 0.5
        return uv, config.focal_px / joints[..., 2] * scale[:, None]

    def paint(
        self, uv: np.ndarray, depth: np.ndarray, pixels_per_metre: np.ndarray, generator: np.random.Generator
    ) -> np.ndarray:
        """One ``(S, S, 3)`` uint8 crop (S = ``crop_size``): bones and joint discs, nearest in front, over a noisy
        background.

        Args:
            uv: ``(21, 2)`` crop pixels; depth: ``(21,)`` metres; pixels_per_metre: ``(21,)``.
        """
        config = self.config
        size = config.crop_size
        pixel_v, pixel_u = (axis.reshape(-1).astype(np.float32) for axis in np.indices((size, size)))
        u, v = uv[:, 0, None].astype(np.float32), uv[:, 1, None].astype(np.float32)
        parents = PARENTS[_BONES]
        # Squared distance of every pixel to every bone segment (start → end), then to every joint centre.
        along_u, along_v = u[_BONES] - u[parents], v[_BONES] - v[parents]
        from_u, from_v = pixel_u - u[parents], pixel_v - v[parents]
        t = np.clip((from_u * along_u + from_v * along_v) / np.maximum(along_u**2 + along_v**2, 1e-6), 0.0, 1.0)
        bone_distance2 = (from_u - t * along_u) ** 2 + (from_v - t * along_v) ** 2
        joint_distance2 = (pixel_u - u) ** 2 + (pixel_v - v) ** 2
        bone_radius = config.bone_radius_m * 0.5 * (pixels_per_metre[parents] + pixels_per_metre[_BONES])
        joint_radius = config.joint_radius_m * pixels_per_metre
        covered = np.concatenate(
            (bone_distance2 <= (bone_radius**2)[:, None], joint_distance2 <= (joint_radius**2)[:, None])
        )
        # Joints sit a little in front of the bones they join, so their discs stay visible.
        depths = np.concatenate((0.5 * (depth[parents] + depth[_BONES]), depth - 1e-3))
        near, far = depth.min(), depth.max()
        shade = 1.0 - 0.5 * (depths - near) / max(far - near, 1e-9)
        colours = np.concatenate((_FINGER_COLOURS[_FINGER_OF_JOINT[_BONES]], 0.5 * _FINGER_COLOURS[_FINGER_OF_JOINT]))
        colours = colours * shade[:, None]
        front = np.argmin(np.where(covered, depths[:, None], np.inf), axis=0)
        hand = covered.any(axis=0)
        coarse = generator.uniform(0.0, 255.0, (4, 4, 3))
        background = np.kron(coarse, np.ones((size // 4, size // 4, 1))).reshape(-1, 3)
        image = np.where(hand[:, None], colours[front], background)
        image = image + generator.normal(scale=config.noise_std, size=image.shape)
        return np.clip(image, 0.0, 255.0).round().astype(np.uint8).reshape(size, size, 3)
