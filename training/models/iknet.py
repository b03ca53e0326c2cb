"""IKNet: joint positions → global joint rotations in one feed-forward pass (Zhou et al. 2020, §7.3).

Input ``[X, D, X_ref, D_ref]`` as ``(N, 84, 3)`` (``addon.core.kinematics.iknet_input``), output
``(N, 21, 4)`` unit quaternions (w, x, y, z), the global rotation of each bone (DESIGN.md).

The network is the paper's: ``depth`` × (Linear → BatchNorm → sigmoid) and a linear output. With
``canonical_frame`` (the default; the paper has no such step) the observed and the rest joints are
first turned into their own hand frames (``kinematics.hand_frame``: wrist → middle MCP, index → little
MCP), so the MLP never has to learn the uniform global rotation; its output ``q_c`` maps the
canonical rest hand to the canonical observed hand, and the global rotation is put back exactly::

    posed = R_obsᵀ · R(q_c) · R_ref · rest   ⇒   q = q_obs* ⊗ q_c ⊗ q_ref

With ``residual`` (also the default, also not the paper's) the MLP's output is a correction ``Δ`` on
top of the closed-form swing-only solution in that canonical frame (``torch_kinematics.swing_chain``,
wrist = identity since both hands sit in their own frames): ``q_c = Δ ⊗ q_swing``. The swing solution
already reproduces clean joints; the network learns what it cannot know — twist, and how to read
noisy joints — starting from the identity correction (its last layer starts near zero).

All of it is plain tensor maths, exported into the same ONNX graph.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from addon.core.skeleton import NUM_JOINTS

from .torch_kinematics import hand_frame_axes, matrix_to_quat, quat_conjugate, quat_multiply, swing_chain

INPUT_ROWS = 4 * NUM_JOINTS


@dataclass(frozen=True)
class IKNetConfig:
    """``depth`` × (Linear ``width`` → BatchNorm → sigmoid), then a linear layer; see the module docstring."""

    width: int = 1024
    depth: int = 6
    canonical_frame: bool = True
    residual: bool = True

    def __post_init__(self) -> None:
        if self.residual and not self.canonical_frame:
            raise ValueError("IKNetConfig: residual needs canonical_frame (the swing solution's wrist is the frame)")


class IKNet(nn.Module):
    """The paper's 7-layer MLP with batch normalisation and sigmoid activations."""

    def __init__(self, config: IKNetConfig | None = None) -> None:
        super().__init__()
        self.config = config or IKNetConfig()
        layers: list[nn.Module] = []
        features = INPUT_ROWS * 3
        for _ in range(self.config.depth):
            layers += [nn.Linear(features, self.config.width), nn.BatchNorm1d(self.config.width), nn.Sigmoid()]
            features = self.config.width
        output = nn.Linear(features, NUM_JOINTS * 4)
        if self.config.residual:
            # Start from the identity correction: a small output plus the identity quaternion.
            nn.init.normal_(output.weight, std=1e-3)
            nn.init.zeros_(output.bias)
        layers.append(output)
        self.layers = nn.Sequential(*layers)
        self.register_buffer("identity", torch.tensor([1.0, 0.0, 0.0, 0.0]), persistent=False)

    def forward_with_raw(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(N, 84, 3)`` → unit global rotations ``(N, 21, 4)`` and the MLP's raw ``(N, 21, 4)`` output.

        Only the MLP runs under an enclosing autocast; the frame and rotation maths stay in float32.
        """
        features = features.float()
        with torch.autocast(features.device.type, enabled=False):
            if self.config.canonical_frame:
                observed_axes = hand_frame_axes(features[:, :NUM_JOINTS])
                rest_axes = hand_frame_axes(features[:, 2 * NUM_JOINTS : 3 * NUM_JOINTS])
                half = 2 * NUM_JOINTS
                features = torch.cat(
                    (
                        torch.einsum("nij,nkj->nki", observed_axes, features[:, :half]),
                        torch.einsum("nij,nkj->nki", rest_axes, features[:, half:]),
                    ),
                    dim=1,
                )
        raw = self.layers(features.flatten(1)).view(-1, NUM_JOINTS, 4).float()
        with torch.autocast(features.device.type, enabled=False):
            if self.config.residual:
                raw = raw + self.identity
            quat = raw / raw.norm(dim=-1, keepdim=True).clamp_min(1e-8)
            if self.config.residual:
                observed_directions = features[:, NUM_JOINTS : 2 * NUM_JOINTS]
                rest_directions = features[:, 3 * NUM_JOINTS :]
                wrist = torch.zeros_like(quat[:, 0]) + self.identity  # (N, 4); no fixed batch in the graph
                quat = quat_multiply(quat, swing_chain(rest_directions, observed_directions, wrist))
            if self.config.canonical_frame:
                to_observed = quat_conjugate(matrix_to_quat(observed_axes))[:, None]
                from_rest = matrix_to_quat(rest_axes)[:, None]
                quat = quat_multiply(to_observed, quat_multiply(quat, from_rest))
        return quat, raw

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """``(N, 84, 3)`` float → ``(N, 21, 4)`` unit global quaternions."""
        return self.forward_with_raw(features)[0]
