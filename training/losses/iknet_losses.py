"""IKNet's losses (Zhou et al. 2020, §7): rotational, unit-norm and positional supervision.

Rotational supervision needs ground-truth rotations (MoCap-like samples); positional supervision
needs only joints, so both kinds of data train together through ``has_rotation``. Weight
regularisation is the optimiser's weight decay. Nothing here is tied to a device.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from addon.core.skeleton import ROOT_JOINT

from ..models.torch_kinematics import forward_kinematics


@dataclass(frozen=True)
class IKLossWeights:
    rotation: float = 1.0
    unit_norm: float = 0.1
    position: float = 1.0


def quaternion_distance(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Sign-invariant ``(..., 4)`` → ``(...)``: ``‖q̂ − q‖²`` against the nearer of ``±q`` (= 2 − 2|q̂·q|)."""
    return 2.0 - 2.0 * (predicted * target).sum(dim=-1).abs()


def iknet_losses(
    quat: torch.Tensor, raw: torch.Tensor, batch: dict[str, torch.Tensor], weights: IKLossWeights | None = None
) -> dict[str, torch.Tensor]:
    """Loss terms of one batch.

    Args:
        quat: ``(N, 21, 4)`` IKNet's unit global rotations.
        raw: ``(N, 21, 4)`` the network's output before normalisation (for the unit-norm term).
        batch: ``features`` ``(N, 84, 3)`` (joints ``X`` in rows 0–20, rest ``X_ref`` in rows 42–62, both
            normalised), ``quat_global`` ``(N, 21, 4)`` targets, ``has_rotation`` ``(N,)`` bool, and
            ``target_joints`` ``(N, 21, 3)``: the clean normalised joints the positional term aims at.

    Returns:
        ``rotation``, ``unit_norm``, ``position`` and their weighted sum ``total``.
    """
    weights = weights or IKLossWeights()
    mask = batch["has_rotation"].float()
    rotation = (quaternion_distance(quat, batch["quat_global"]).mean(dim=-1) * mask).sum() / mask.sum().clamp_min(1.0)
    unit_norm = ((raw.float().norm(dim=-1) - 1.0) ** 2).mean()
    rest = batch["features"][:, 42:63].float()
    posed = forward_kinematics(quat, rest)
    # X is relative to the middle MCP; FK puts the wrist at the origin. Compare root-relative.
    posed = posed - posed[:, ROOT_JOINT : ROOT_JOINT + 1]
    position = ((posed - batch["target_joints"]) ** 2).sum(dim=-1).mean()
    total = weights.rotation * rotation + weights.unit_norm * unit_norm + weights.position * position
    return {"rotation": rotation, "unit_norm": unit_norm, "position": position, "total": total}
