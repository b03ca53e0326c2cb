"""Differentiable, ONNX-exportable twins of the core's rotation maths, kinematics and hand frame.

Same conventions as ``addon/core/rotations.py`` and ``addon/core/kinematics.py`` ((w, x, y, z) Hamilton
quaternions, ``quat_global[b]`` turns bone ``b``'s rest vector into its posed one, DESIGN.md joint
order); the tables are the core's. ``tests/test_torch_kinematics.py`` checks each against its numpy original.
"""

from __future__ import annotations

import functools

import torch

from addon.core.skeleton import JOINT_INDEX, JOINTS, NUM_JOINTS, PARENTS, REFERENCE_BONE


@functools.cache
def _parents_on(device: torch.device) -> torch.Tensor:
    """``(21,)`` parent index of each joint (the wrist its own), made once per device: a copy to a GPU every step
    would make the host wait for the GPU's queued work."""
    return torch.as_tensor(PARENTS.clip(min=0), device=device)


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a ⊗ b`` of ``(..., 4)`` tensors (rotate by ``b`` first)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        dim=-1,
    )


def quat_conjugate(quat: torch.Tensor) -> torch.Tensor:
    """``(w, −x, −y, −z)``: the inverse of a unit quaternion."""
    return torch.cat((quat[..., :1], -quat[..., 1:]), dim=-1)


def quat_rotate(quat: torch.Tensor, vectors: torch.Tensor) -> torch.Tensor:
    """Rotate ``(..., 3)`` vectors by unit ``(..., 4)`` quaternions: ``v + 2w (u × v) + 2 u × (u × v)``."""
    w, u = quat[..., :1], quat[..., 1:]
    uv = torch.linalg.cross(u, vectors, dim=-1)
    return vectors + 2.0 * (w * uv + torch.linalg.cross(u, uv, dim=-1))


def quat_between(source: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Shortest-arc rotation taking unit ``(..., 3)`` directions ``source`` onto ``target`` (``(..., 4)``).

    The half-way quaternion ``(1 + s·t, s × t)``, normalised; a tiny bias on ``w`` keeps the exactly
    opposite case finite (it never occurs between a finger bone and its parent's direction).
    """
    w = 1.0 + (source * target).sum(dim=-1, keepdim=True) + 1e-6
    quat = torch.cat((w, torch.linalg.cross(source, target, dim=-1)), dim=-1)
    return quat / quat.norm(dim=-1, keepdim=True)


def swing_chain(rest_directions: torch.Tensor, observed_directions: torch.Tensor, wrist: torch.Tensor) -> torch.Tensor:
    """Swing-only IK down each finger, as ``addon.core.analytic_ik.swing_ik`` after its wrist step.

    Args:
        rest_directions, observed_directions: ``(N, 21, 3)`` unit bone directions.
        wrist: ``(N, 4)`` the wrist's global rotation (palm bones share it).

    Returns:
        ``(N, 21, 4)``: each finger bone turns its parent's rotation by the shortest arc onto its
        observed direction; twist is inherited.
    """
    rotations = [wrist]
    for bone in range(1, NUM_JOINTS):
        parent = rotations[PARENTS[bone]]
        if JOINTS[bone].segment == 1:
            rotations.append(wrist)
            continue
        carried = quat_rotate(parent, rest_directions[:, bone])
        rotations.append(quat_multiply(quat_between(carried, observed_directions[:, bone]), parent))
    return torch.stack(rotations, dim=1)


def matrix_to_quat(matrix: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` → unit quaternions ``(..., 4)`` (sign unspecified).

    Shepperd's method, as ``rotations.from_matrix``: row k of the symmetric matrix below is
    ``4 q_k (w, x, y, z)``; the row with the largest diagonal entry is the best conditioned.
    """
    m = matrix
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    s21, s02, s10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    a01, a02, a12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    rows = torch.stack(
        (
            torch.stack((1 + m00 + m11 + m22, s21, s02, s10), dim=-1),
            torch.stack((s21, 1 + m00 - m11 - m22, a01, a02), dim=-1),
            torch.stack((s02, a01, 1 - m00 + m11 - m22, a12), dim=-1),
            torch.stack((s10, a02, a12, 1 - m00 - m11 + m22), dim=-1),
        ),
        dim=-2,
    )
    best = torch.diagonal(rows, dim1=-2, dim2=-1).argmax(dim=-1)
    index = best[..., None, None].expand(*best.shape, 1, 4)
    chosen = torch.gather(rows, -2, index).squeeze(-2)
    return chosen / chosen.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def hand_frame_axes(joints: torch.Tensor) -> torch.Tensor:
    """``(..., 21, 3)`` → ``(..., 3, 3)`` rows x, y, z of ``kinematics.hand_frame`` (``p_frame = R p``)."""
    wrist, middle = joints[..., REFERENCE_BONE[0], :], joints[..., REFERENCE_BONE[1], :]
    x = middle - wrist
    x = x / x.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    z = joints[..., JOINT_INDEX["little_mcp"], :] - joints[..., JOINT_INDEX["index_mcp"], :]
    z = z - (z * x).sum(dim=-1, keepdim=True) * x
    z = z / z.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    y = torch.linalg.cross(z, x, dim=-1)
    return torch.stack((x, y, z), dim=-2)


def bone_vectors(joints: torch.Tensor) -> torch.Tensor:
    """``(..., 21, 3)`` → ``joint[b] − joint[parent(b)]``, entry 0 zero."""
    return joints - joints[..., _parents_on(joints.device), :]


def forward_kinematics(quat_global: torch.Tensor, rest_joints: torch.Tensor) -> torch.Tensor:
    """``(N, 21, 4)`` global rotations and ``(N, 21, 3)`` rest joints → ``(N, 21, 3)`` posed joints, wrist at 0."""
    posed_bones = quat_rotate(quat_global, bone_vectors(rest_joints))
    positions = [torch.zeros_like(posed_bones[:, 0])]
    for bone in range(1, NUM_JOINTS):
        positions.append(positions[PARENTS[bone]] + posed_bones[:, bone])
    return torch.stack(positions, dim=1)
