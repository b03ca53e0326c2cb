"""IKNet's training data: sampled poses (``pose_sampler``) turned into IKNet inputs, with a noise
model standing in for DetNet's errors until DetNet's own predictions replace it ("3DPosData").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from addon.core import kinematics
from addon.core.skeleton import NUM_JOINTS, PARENTS

from ..render.pose_sampler import PoseBatch


@dataclass(frozen=True)
class JointNoiseConfig:
    """DetNet-like corruption of metric joints (metres, camera axes).

    Attributes:
        clean_fraction: share of samples left exact.
        gaussian_mm: per-coordinate standard deviation of the largest Gaussian noise; each noisy
            sample draws its own level uniformly in ``[0, gaussian_mm]``.
        outlier_probability: chance per joint of an outlier.
        outlier_mm: per-coordinate standard deviation of an outlier's offset.
        bone_scale_std: per-bone relative length error (DetNet's bones are not the model's).
    """

    clean_fraction: float = 0.35
    gaussian_mm: float = 8.0
    outlier_probability: float = 0.02
    outlier_mm: float = 20.0
    bone_scale_std: float = 0.03


def corrupt_joints(joints: np.ndarray, generator: np.random.Generator, config: JointNoiseConfig) -> np.ndarray:
    """``(N, 21, 3)`` metric joints → corrupted copies (bone scaling, Gaussian noise, outliers)."""
    count = len(joints)
    noisy = generator.uniform(size=count) >= config.clean_fraction
    bones = kinematics.bone_vectors(joints)
    bones *= 1.0 + generator.normal(scale=config.bone_scale_std, size=(count, NUM_JOINTS, 1)) * noisy[:, None, None]
    scaled = np.zeros_like(joints)
    scaled[:, 0] = joints[:, 0]
    for bone in range(1, NUM_JOINTS):
        scaled[:, bone] = scaled[:, PARENTS[bone]] + bones[:, bone]
    level = generator.uniform(0.0, config.gaussian_mm, size=(count, 1, 1)) * 1e-3 * noisy[:, None, None]
    scaled += generator.normal(size=joints.shape) * level
    outliers = (generator.uniform(size=(count, NUM_JOINTS, 1)) < config.outlier_probability) & noisy[:, None, None]
    scaled += outliers * generator.normal(scale=config.outlier_mm * 1e-3, size=joints.shape)
    return scaled


@dataclass(frozen=True)
class IKSamples:
    """One batch for IKNet, float32.

    Attributes:
        features: ``(N, 84, 3)`` ``[X, D, X_ref, D_ref]`` of the (possibly corrupted) joints.
        target_joints: ``(N, 21, 3)`` the clean joints, normalised as ``X`` is.
        quat_global: ``(N, 21, 4)`` ground-truth global rotations.
    """

    features: np.ndarray
    target_joints: np.ndarray
    quat_global: np.ndarray


def make_ik_samples(poses: PoseBatch, input_joints: np.ndarray) -> IKSamples:
    """IKNet inputs from ``(N, 21, 3)`` observed joints and the poses' rest joints, targets from the poses."""
    return IKSamples(
        features=kinematics.iknet_input(input_joints, poses.rest_joints).astype(np.float32),
        target_joints=kinematics.normalize_joints(poses.joints).astype(np.float32),
        quat_global=poses.quat_global.astype(np.float32),
    )
