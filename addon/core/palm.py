"""Roll-free frames of a hand: its palm frame and each finger bone's anatomical frame, from joint positions (no bpy).

Both are ``(..., 3, 3)`` rotations whose columns are axes in the space the positions are given in (an armature's,
the world's); they depend on where a rig's joints are, never on its bone rolls, so two rigs built unalike get frames
that mean the same thing.

**Palm frame** ``H``: columns the hand direction ``d`` (the hand bone, head → tail), the palmar normal ``n`` (the
normal of the triangle wrist, index-side knuckle, little-side knuckle, facing the palm, made orthogonal to ``d``)
and ``d × n``, which points to the thumb side of a right hand and away from it on a left one (a mirror flips a cross
product).

**Anatomical frame** ``A`` of a finger bone: columns its flexion axis ``x`` (a positive turn about it curls the
bone into the palm), its direction ``y`` (head → tail) and ``z = x × y`` (palmar). ``x = y × n``, the rule our rig's
rolls follow (``bone_space``): ``n`` is the palm normal, and a thumb bone's axis is turned about the bone by the
thumb's nail tilt (``bone_space.THUMB_DORSAL_TILT_DEG``, opposite ways on the two sides). A bone within
``PARALLEL_LIMIT_DEG`` of the palm normal (a finger curled near 90° at rest) takes the palm's ``d × n`` made
orthogonal to it instead, which a finger's curl leaves unchanged.
"""

from __future__ import annotations

import numpy as np

from . import rotations
from .bone_space import THUMB_DORSAL_TILT_DEG

PARALLEL_LIMIT_DEG = 12.0
"""Below this angle between a bone and the palm normal, ``y × n`` no longer fixes the flexion axis well."""


def _unit(vectors: np.ndarray) -> np.ndarray:
    return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)


def palm_frame(
    wrist: np.ndarray, hand_tail: np.ndarray, index_knuckle: np.ndarray, little_knuckle: np.ndarray, hand: str
) -> np.ndarray:
    """``(..., 3, 3)`` the palm frame (module docstring) of a ``hand`` (``"right"`` or ``"left"``) hand.

    Args:
        wrist: ``(..., 3)`` the hand bone's head.
        hand_tail: ``(..., 3)`` the hand bone's tail.
        index_knuckle: ``(..., 3)`` the knuckle nearer the index finger (the index MCP, or the middle's when the
            index is missing).
        little_knuckle: ``(..., 3)`` the knuckle nearer the little finger.
        hand: the side, which sets which way the normal faces.
    """
    along = _unit(np.asarray(hand_tail, dtype=np.float64) - wrist)
    normal = np.cross(np.asarray(index_knuckle, dtype=np.float64) - wrist, np.asarray(little_knuckle) - wrist)
    normal = normal if hand == "right" else -normal
    normal = _unit(normal - np.sum(normal * along, axis=-1, keepdims=True) * along)
    return np.stack((along, normal, np.cross(along, normal)), axis=-1)


def anatomical_frames(
    heads: np.ndarray, tails: np.ndarray, palm: np.ndarray, thumb: np.ndarray, hand: str
) -> np.ndarray:
    """``(N, 3, 3)`` each finger bone's anatomical frame (module docstring), in the space of the positions.

    Args:
        heads: ``(N, 3)`` bone heads.
        tails: ``(N, 3)`` bone tails.
        palm: ``(3, 3)`` the hand's palm frame in the same space (``palm_frame``).
        thumb: ``(N,)`` bool, which bones are the thumb's.
        hand: ``"right"`` or ``"left"``.
    """
    direction = _unit(np.asarray(tails, dtype=np.float64) - heads)
    flexion = np.cross(direction, palm[:, 1])
    parallel = np.linalg.norm(flexion, axis=-1) < np.sin(np.radians(PARALLEL_LIMIT_DEG))
    flexion[parallel] = palm[:, 2] - (direction[parallel] @ palm[:, 2])[:, None] * direction[parallel]
    flexion = _unit(flexion)
    # y × R(y, θ) n = R(y, θ) (y × n): turning the normal about a thumb bone turns its flexion axis alike.
    thumb = np.asarray(thumb, dtype=bool)
    tilt = np.radians(THUMB_DORSAL_TILT_DEG) * (-1.0 if hand == "right" else 1.0)
    flexion[thumb] = rotations.rotate(rotations.from_axis_angle(direction[thumb] * tilt), flexion[thumb])
    return np.stack((flexion, direction, np.cross(flexion, direction)), axis=-1)


def carried(posed: np.ndarray, rest: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` a frame rigid with a bone, carried from rest to a pose: ``P · B⁻¹ · F``.

    Args:
        posed: ``(..., 3, 3)`` the bone's posed frame ``P``.
        rest: ``(..., 3, 3)`` its rest frame ``B``, in the same space as ``frame``.
        frame: ``(..., 3, 3)`` the frame at rest ``F`` (a palm or anatomical frame).
    """
    return posed @ np.swapaxes(rest, -1, -2) @ frame
