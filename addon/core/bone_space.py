"""The hand rig's bone axes and the conversion of global bone rotations into Blender pose-bone values (no bpy).

Shapes use ``T`` frames, ``J = 21`` joints in DESIGN.md order and ``A = 16`` articulated joints in
``ARTICULATED_JOINTS`` order (one Blender bone each, ``skeleton.blender_bone_names``). Rotation matrices act
on column vectors; quaternions are (w, x, y, z).

**Armature space.** The rig's armature space is the capture camera's frame in OpenGL axes (x right, y up,
z towards the viewer; metres), ``ARMATURE_FROM_CAMERA`` = diag(1, −1, −1) from the OpenCV camera axes (x right,
y down, z forward) the captures use. That is a Blender camera's own frame, and the frame Y-up formats such as
BVH expect: a camera parented to the rig with an identity transform sees the hand as the footage does, and
``.bvh`` files (written in armature space) come out upright. The rig object's world rotation ``RIG_EULER`` (90°
about X, the usual Y-up → Z-up turn) makes the capture camera look along Blender's +Y with image up = +Z, so
Blender's front view shows the footage's view; overall ``CAMERA_TO_BLENDER`` takes OpenCV camera axes to
Blender world axes. Rest bones sit at the hand-model rest joints mapped the same way (a global rotation ``q``
takes hand-model rest vectors to camera vectors, DESIGN.md), so armature-space rotations are ``F q F⁻¹``
(``F = ARMATURE_FROM_CAMERA``).

**Bone axes (rolls).** Every bone's local Y runs head → tail (Blender's rule) and its local X is the flexion
axis ``n × d``, with ``d`` the bone direction and ``n`` the dorsal normal made orthogonal to ``d`` (the
hand-model frame's +y for the fingers of a right hand, turned ``THUMB_DORSAL_TILT_DEG`` about the thumb's
bones, whose nail faces sideways); so local Z is palmar, and a positive rotation about local X curls a bone
into the palm on every finger. A left rig is the x-mirror of a right one with Blender's mirror convention
(X flips, Y and Z mirror), so the same holds there: ``X_L = −M X_R``, ``Y_L = M Y_R``, ``Z_L = M Z_R``.

**Pose values.** Blender evaluates a pose bone as ``P_b = P_p · M_p⁻¹ · M_b · L_b`` with ``M`` the
armature-space rest matrices (rotation ``B``, translation the head) and ``L_b`` the pose-bone channels. Its
rotation part is ``rot(P_b) = G_p B_p · B_p⁻¹ B_b · pose_b`` where ``G = rot(P) B⁻¹`` is the rotation a bone
has turned by from rest, in armature space. So ``G_b B_b = G_p B_b pose_b``, i.e. ``G_b = G_p (B_b pose_b
B_b⁻¹)``, and the pose quaternion that makes ``G_b`` the captured global rotation is::

    pose_b = B_b⁻¹ · (G_p⁻¹ G_b) · B_b,    G_b = F · q[ARTICULATED_ROTATION[b]] · F⁻¹,  G_p the parent bone's,

i.e. ``pose_b = B'⁻¹ (q_p⁻¹ q_b) B'`` with ``B' = F⁻¹ B_b`` the rest axes in camera axes. ``q_p⁻¹ q_b`` is
``kinematics.global_to_local`` once the palm bones share the wrist's rotation (they are rigid with the palm,
``PALM_BONES``; the hand bone carries ``q_0``). Positions then follow: a child's posed head is
``head_p + G_p (head_b − head_p)``, which is FK's joint when the palm is rigid.
"""

from __future__ import annotations

import numpy as np

from . import kinematics, rotations
from .skeleton import ARTICULATED_JOINTS, ARTICULATED_ROTATION, ARTICULATED_TAIL, JOINTS, PALM_BONES, PARENTS

ARMATURE_FROM_CAMERA: np.ndarray = np.diag([1.0, -1.0, -1.0])
"""``(3, 3)`` OpenCV camera axes (x right, y down, z forward) → the rig's armature axes (x right, y up, z towards
the viewer): a half turn about x."""

RIG_EULER: tuple[float, float, float] = (np.pi / 2.0, 0.0, 0.0)
"""XYZ Euler angles (radians) of the rig object: armature +y (image up) → Blender +Z, +z → Blender −Y."""

CAMERA_TO_BLENDER: np.ndarray = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""``(3, 3)`` OpenCV camera axes → Blender world axes through the rig, ``R_x(90°) · ARMATURE_FROM_CAMERA``:
x → +X, y (down) → −Z, z (forward) → +Y."""

THUMB_DORSAL_TILT_DEG = 50.0
"""The thumb's nail faces sideways: its dorsal normal is the palm's turned this far about each thumb bone
(the value the training pose sampler's anatomical axes use)."""

MIRROR_X: np.ndarray = np.diag([-1.0, 1.0, 1.0])
"""``(3, 3)`` the reflection x → −x that turns a right hand into a left one (DESIGN.md, Handedness)."""

ARTICULATED_PARENT: np.ndarray = np.array(
    [-1 if PARENTS[joint] < 0 else ARTICULATED_JOINTS.index(int(PARENTS[joint])) for joint in ARTICULATED_JOINTS],
    dtype=np.int64,
)
"""``(16,)`` index into ``ARTICULATED_JOINTS`` of each bone's parent bone (-1 for the hand bone): the bone of
the joint it hangs from; each finger's first bone hangs off the hand bone."""


def dorsal_normal(rest_joints: np.ndarray, hand: str) -> np.ndarray:
    """``(3,)`` unit normal of the back of the hand at rest, from the palm's joints.

    ``kinematics.hand_frame``'s y axis (its z runs index → little MCP, its x wrist → middle MCP) points to the
    back of a right hand and, since a mirror flips a cross product, to the palm of a left one.

    Args:
        rest_joints: ``(21, 3)`` rest joints, any rigid placement.
        hand: ``"right"`` or ``"left"``: the chirality of ``rest_joints``.
    """
    _, axes = kinematics.hand_frame(rest_joints)
    return axes[1] if hand == "right" else -axes[1]


def bone_rest_axes(rest_joints: np.ndarray, hand: str) -> np.ndarray:
    """``(16, 3, 3)`` rest rotation ``B`` of each bone in armature space (see the module docstring).

    Columns are the bone's local X (flexion axis), Y (head → tail, ``ARTICULATED_JOINTS[a]`` →
    ``ARTICULATED_TAIL[a]``) and Z (palmar); each matrix is a proper rotation.

    Args:
        rest_joints: ``(21, 3)`` rest joints of a ``hand`` hand.
        hand: ``"right"`` or ``"left"``.
    """
    rest_joints = np.asarray(rest_joints, dtype=np.float64)
    heads = rest_joints[list(ARTICULATED_JOINTS)]
    directions = rest_joints[ARTICULATED_TAIL] - heads
    directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    dorsal = np.tile(dorsal_normal(rest_joints, hand), (len(ARTICULATED_JOINTS), 1))
    thumb = np.array([JOINTS[joint].finger == "thumb" for joint in ARTICULATED_JOINTS])
    # A mirror reverses the sense of a turn, so the left thumb's normal turns the other way about its bone.
    tilt = np.radians(THUMB_DORSAL_TILT_DEG) * (-1.0 if hand == "right" else 1.0)
    dorsal[thumb] = rotations.rotate(rotations.from_axis_angle(directions[thumb] * tilt), dorsal[thumb])
    dorsal -= np.sum(dorsal * directions, axis=-1, keepdims=True) * directions
    dorsal /= np.linalg.norm(dorsal, axis=-1, keepdims=True)
    # On a mirrored hand n and d mirror as vectors, so n × d comes out as −M(n_R × d_R): Blender's mirrored X.
    flexion = np.cross(dorsal, directions)
    return np.stack((flexion, directions, np.cross(flexion, directions)), axis=-1)


def parent_local(quat_global: np.ndarray) -> np.ndarray:
    """``(..., 21, 4)`` global → ``(..., 16, 4)`` each bone's rotation relative to its parent bone, ``G_p⁻¹ G_b``.

    ``kinematics.global_to_local`` of the rotations with the palm bones (rigid with the palm) set to the
    wrist's, taken at the bone each articulated joint drives; the hand bone's is ``q_0``.
    """
    rigid = np.array(quat_global, dtype=np.float64)
    rigid[..., list(PALM_BONES), :] = rigid[..., :1, :]
    return kinematics.global_to_local(rigid)[..., ARTICULATED_ROTATION, :]


def to_armature(points: np.ndarray) -> np.ndarray:
    """``(..., 3)`` points or vectors in camera (or hand-model rest) axes → armature axes."""
    return np.asarray(points, dtype=np.float64) @ ARMATURE_FROM_CAMERA.T


def pose_quaternions(quat_global: np.ndarray, rest_axes: np.ndarray) -> np.ndarray:
    """Blender pose-bone quaternions ``B'⁻¹ (q_p⁻¹ q_b) B'`` for a capture, continuous in time.

    Args:
        quat_global: ``(T, 21, 4)`` global rotations (CaptureResult ``quat_global``), time on axis 0.
        rest_axes: ``(16, 3, 3)`` each bone's armature-space rest rotation ``B`` (``Bone.matrix_local``'s 3×3, or
            ``bone_rest_axes``).

    Returns:
        ``(T, 16, 4)`` unit (w, x, y, z) in ``ARTICULATED_JOINTS`` order, the first frame with ``w ≥ 0`` and each
        later one on the hemisphere of the one before (``rotations.make_continuous``).
    """
    rest = rotations.from_matrix(ARMATURE_FROM_CAMERA.T @ np.asarray(rest_axes, dtype=np.float64))
    local = parent_local(quat_global)
    pose = rotations.multiply(rotations.multiply(rotations.conjugate(rest), local), rest)
    return rotations.make_continuous(rotations.canonical(rotations.normalize(pose)), axis=0)


def pose_locations(root_position: np.ndarray, rest_head: np.ndarray, rest_axes: np.ndarray) -> np.ndarray:
    """Pose-bone ``location`` of the parentless hand bone that puts its head at ``root_position``.

    The location is in the bone's rest axes from its rest head: posed head = ``head + B · location``.

    Args:
        root_position: ``(T, 3)`` wrist positions, OpenCV camera axes, metres (``root_cam``).
        rest_head: ``(3,)`` the hand bone's rest head, armature space.
        rest_axes: ``(3, 3)`` the hand bone's rest rotation ``B``.

    Returns:
        ``(T, 3)`` metres.
    """
    return (to_armature(root_position) - rest_head) @ np.asarray(rest_axes, dtype=np.float64)
