"""Forward kinematics, global ↔ parent-local rotations, skinning, and the normalised joint features
DetNet and IKNet use.

Shapes use ``J = 21`` joints in DESIGN.md order (``skeleton.JOINT_NAMES``) and ``A = 16`` articulated
joints (``skeleton.ARTICULATED_JOINTS``); leading ``...`` axes broadcast (batch, time).

Rotation convention (DESIGN.md): ``quat_global[b]`` is the global rotation of bone ``b`` (parent(b) → b)
taking its rest vector (hand-model rest frame) to its posed vector (camera axes)::

    posed_joint[b] = posed_joint[parent(b)] + R(quat_global[b]) · (rest_joint[b] − rest_joint[parent(b)])

Entry 0 is the wrist's own (global hand) rotation. The parent-local rotation of bone ``b`` is
``local[b] = quat_global[parent(b)]⁻¹ · quat_global[b]`` (``local[0] = quat_global[0]``), so a chain of
locals composes back to the global one.
"""

from __future__ import annotations

import numpy as np

from . import rotations
from .skeleton import (
    ARTICULATED_JOINTS,
    ARTICULATED_ROTATION,
    JOINT_INDEX,
    NUM_JOINTS,
    PARENTS,
    REFERENCE_BONE,
    ROOT_JOINT,
)

_EPS = 1e-12


def bone_vectors(joints: np.ndarray) -> np.ndarray:
    """``(..., 21, 3)`` joints → ``(..., 21, 3)`` bone vectors ``joint[b] − joint[parent(b)]``; entry 0 is zero."""
    joints = np.asarray(joints, dtype=np.float64)
    parents = np.where(PARENTS < 0, 0, PARENTS)
    return joints - joints[..., parents, :]


def bone_directions(joints: np.ndarray) -> np.ndarray:
    """``(..., 21, 3)`` unit bone vectors (the paper's delta ``D``); entry 0 is zero."""
    vectors = bone_vectors(joints)
    lengths = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return np.where(lengths > _EPS, vectors / np.maximum(lengths, _EPS), 0.0)


def reference_length(joints: np.ndarray) -> np.ndarray:
    """``(...,)`` length of the reference bone, wrist → middle MCP, in the joints' units."""
    joints = np.asarray(joints, dtype=np.float64)
    parent, child = REFERENCE_BONE
    return np.linalg.norm(joints[..., child, :] - joints[..., parent, :], axis=-1)


def normalize_joints(joints: np.ndarray) -> np.ndarray:
    """DetNet's xyz: ``(..., 21, 3)`` joints made relative to the middle MCP and divided by the
    reference-bone length. Axes are unchanged (camera axes for camera-space input)."""
    joints = np.asarray(joints, dtype=np.float64)
    scale = np.maximum(reference_length(joints), _EPS)[..., None, None]
    return (joints - joints[..., ROOT_JOINT : ROOT_JOINT + 1, :]) / scale


def iknet_input(joints: np.ndarray, rest_joints: np.ndarray) -> np.ndarray:
    """IKNet's input ``[X, D, X_ref, D_ref]`` as ``(..., 84, 3)``.

    Args:
        joints: ``(..., 21, 3)`` posed joints, any scale and origin (e.g. DetNet's xyz).
        rest_joints: ``(21, 3)`` or ``(..., 21, 3)`` rest joints of the hand model at the fitted β.

    Returns:
        ``X``, ``D`` (unit bone directions), ``X_ref``, ``D_ref`` stacked along the joint axis, each
        normalised as DetNet's xyz is (root-relative, reference bone of length 1).
    """
    x = normalize_joints(joints)
    x_ref = np.broadcast_to(normalize_joints(rest_joints), x.shape)
    return np.concatenate((x, bone_directions(x), x_ref, bone_directions(x_ref)), axis=-2)


def forward_kinematics(
    quat_global: np.ndarray, rest_joints: np.ndarray, root_position: np.ndarray | None = None
) -> np.ndarray:
    """Posed joints from global bone rotations.

    Args:
        quat_global: ``(..., 21, 4)`` global rotations (w, x, y, z); entry 0 is not used for positions.
        rest_joints: ``(..., 21, 3)`` rest joints (hand-model rest frame), broadcasting.
        root_position: ``(..., 3)`` posed wrist position; the origin if omitted.

    Returns:
        ``(..., 21, 3)`` posed joints in the target frame (camera axes), rest units (metres).
    """
    rest_bones = bone_vectors(rest_joints)
    posed_bones = rotations.rotate(quat_global, rest_bones)
    shape = np.broadcast_shapes(posed_bones.shape, np.shape(rest_joints))
    posed = np.zeros(shape)
    if root_position is not None:
        posed[..., 0, :] = root_position
    # Parents precede children, so one pass in joint order accumulates every chain.
    for bone in range(1, NUM_JOINTS):
        posed[..., bone, :] = posed[..., PARENTS[bone], :] + posed_bones[..., bone, :]
    return posed


def global_to_local(quat_global: np.ndarray) -> np.ndarray:
    """``(..., 21, 4)`` global → parent-local rotations: ``local[b] = global[parent(b)]⁻¹ · global[b]``."""
    quat_global = np.asarray(quat_global, dtype=np.float64)
    parents = np.where(PARENTS < 0, 0, PARENTS)
    parent_rotation = quat_global[..., parents, :].copy()
    parent_rotation[..., 0, :] = rotations.identity_quat()
    return rotations.multiply(rotations.conjugate(parent_rotation), quat_global)


def local_to_global(quat_local: np.ndarray) -> np.ndarray:
    """``(..., 21, 4)`` parent-local → global rotations, composing down each chain."""
    quat_local = np.asarray(quat_local, dtype=np.float64)
    quat_global = quat_local.copy()
    for bone in range(1, NUM_JOINTS):
        quat_global[..., bone, :] = rotations.multiply(quat_global[..., PARENTS[bone], :], quat_local[..., bone, :])
    return quat_global


def articulated_transforms(
    quat_global: np.ndarray, rest_joints: np.ndarray, posed_joints: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rigid transform of each articulated joint: ``x ↦ R x + t`` maps rest space to posed space.

    Args:
        quat_global: ``(..., 21, 4)`` global rotations.
        rest_joints: ``(..., 21, 3)`` rest joints.
        posed_joints: ``(..., 21, 3)`` posed joints (``forward_kinematics`` of the same rotations).

    Returns:
        ``R`` ``(..., 16, 3, 3)`` and ``t`` ``(..., 16, 3)`` in ``ARTICULATED_JOINTS`` order; joint ``j``
        turns about its rest position by the rotation of the bone that starts at it.
    """
    matrices = rotations.to_matrix(np.asarray(quat_global)[..., ARTICULATED_ROTATION, :])
    rest = np.asarray(rest_joints, dtype=np.float64)[..., ARTICULATED_JOINTS, :]
    posed = np.asarray(posed_joints, dtype=np.float64)[..., ARTICULATED_JOINTS, :]
    translations = posed - np.einsum("...ij,...j->...i", matrices, rest)
    return matrices, translations


def skin_vertices(
    rest_vertices: np.ndarray,
    skin_weights: np.ndarray,
    quat_global: np.ndarray,
    rest_joints: np.ndarray,
    posed_joints: np.ndarray,
) -> np.ndarray:
    """Linear blend skinning.

    Args:
        rest_vertices: ``(V, 3)`` or ``(..., V, 3)`` rest vertices (hand-model rest frame).
        skin_weights: ``(V, 16)`` weights over ``ARTICULATED_JOINTS``, rows summing to 1.
        quat_global, rest_joints, posed_joints: as for ``articulated_transforms``.

    Returns:
        ``(..., V, 3)`` posed vertices: ``Σ_j w_vj (R_j v + t_j)``.
    """
    matrices, translations = articulated_transforms(quat_global, rest_joints, posed_joints)
    blended_matrices = np.einsum("va,...aij->...vij", skin_weights, matrices)
    blended_translations = np.einsum("va,...ai->...vi", skin_weights, translations)
    return np.einsum("...vij,...vj->...vi", blended_matrices, rest_vertices) + blended_translations


def hand_frame(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The hand-model rest frame of a set of joints (DESIGN.md): origin at the wrist, ``+x`` towards the
    middle MCP, ``+z`` from the index MCP towards the little MCP made orthogonal to ``x``, ``y = z × x``.

    Args:
        joints: ``(..., 21, 3)``.

    Returns:
        ``origin`` ``(..., 3)`` and ``axes`` ``(..., 3, 3)`` whose rows are the frame's x, y, z axes, so
        ``(p − origin) @ axes.T`` expresses points in the frame.
    """
    joints = np.asarray(joints, dtype=np.float64)
    wrist, middle = joints[..., REFERENCE_BONE[0], :], joints[..., REFERENCE_BONE[1], :]
    x = middle - wrist
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    z = joints[..., JOINT_INDEX["little_mcp"], :] - joints[..., JOINT_INDEX["index_mcp"], :]
    z = z - np.sum(z * x, axis=-1, keepdims=True) * x
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return wrist, np.stack((x, y, z), axis=-2)
