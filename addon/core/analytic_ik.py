"""A closed-form IK baseline: global rotations from joint positions by swings alone.

The palm (wrist, thumb CMC and the four MCPs) is rigid, so the wrist rotation is the best rotation
of its rest points onto the observed ones (Kabsch). Down each finger, a bone's rotation is its
parent's followed by the shortest arc taking the parent-carried rest direction onto the observed
direction. Twist about a bone is never observed, so it is inherited unchanged: that is what IKNet
must do better than. Used by the IK evaluation for comparison.
"""

from __future__ import annotations

import numpy as np

from . import kinematics, rotations
from .skeleton import JOINTS, NUM_JOINTS, PALM_BONES, PARENTS

PALM_JOINTS: tuple[int, ...] = (0, *PALM_BONES)
"""The wrist and the first joint of each finger: the rigid palm."""


def rigid_rotation(rest_points: np.ndarray, observed_points: np.ndarray) -> np.ndarray:
    """Least-squares rotation (Kabsch) taking centred ``(..., P, 3)`` rest points onto observed ones.

    Returns:
        ``(..., 4)`` unit quaternions, ``w >= 0``.
    """
    rest = rest_points - rest_points.mean(axis=-2, keepdims=True)
    observed = observed_points - observed_points.mean(axis=-2, keepdims=True)
    covariance = np.einsum("...pi,...pj->...ij", observed, rest)
    u, _, vt = np.linalg.svd(covariance)
    # Flip the last singular direction where needed so the result is a rotation, not a reflection.
    sign = np.sign(np.linalg.det(u @ vt))
    u[..., :, -1] *= sign[..., None]
    return rotations.from_matrix(u @ vt)


def swing_ik(joints: np.ndarray, rest_joints: np.ndarray) -> np.ndarray:
    """Global bone rotations ``(..., 21, 4)`` reproducing the bone directions of ``(..., 21, 3)`` joints.

    Args:
        joints: observed joints, any origin and scale (e.g. DetNet's xyz).
        rest_joints: ``(21, 3)`` or ``(..., 21, 3)`` rest joints of the hand model.
    """
    observed = kinematics.normalize_joints(joints)
    rest = np.broadcast_to(kinematics.normalize_joints(rest_joints), observed.shape)
    palm = list(PALM_JOINTS)
    wrist = rigid_rotation(rest[..., palm, :], observed[..., palm, :])
    quat = np.empty((*observed.shape[:-1], 4))
    quat[..., 0, :] = wrist
    rest_directions = kinematics.bone_directions(rest)
    observed_directions = kinematics.bone_directions(observed)
    for bone in range(1, NUM_JOINTS):
        if JOINTS[bone].segment == 1:
            quat[..., bone, :] = wrist
            continue
        parent_rotation = quat[..., PARENTS[bone], :]
        carried = rotations.rotate(parent_rotation, rest_directions[..., bone, :])
        swing = rotations.from_two_vectors(carried, observed_directions[..., bone, :])
        quat[..., bone, :] = rotations.multiply(swing, parent_rotation)
    return rotations.canonical(rotations.normalize(quat))
