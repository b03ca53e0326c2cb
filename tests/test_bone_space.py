"""The rig's bone axes and the global → pose-bone conversion, checked against a numpy model of Blender's
pose evaluation (``P_b = P_p · M_p⁻¹ · M_b · L_b``), so the maths is pinned without Blender."""

import numpy as np
import pytest

from addon.core import bone_space, kinematics, rotations
from addon.core.hand_model import default_hand_model
from addon.core.skeleton import ARTICULATED_JOINTS, ARTICULATED_ROTATION, ARTICULATED_TAIL, JOINTS, PALM_BONES


@pytest.fixture
def rng():
    return np.random.default_rng(5)


def rest_joints(hand):
    joints = default_hand_model().rest_joints(np.linspace(-1.0, 1.0, 10))
    return joints @ bone_space.MIRROR_X if hand == "left" else joints


def random_pose(rng, frames, hand):
    """Global rotations from random local ones within ±40° (palm bones rigid with the wrist)."""
    local = rotations.from_axis_angle(rng.uniform(-1.0, 1.0, (frames, 21, 3)) * np.radians(40.0) / np.sqrt(3.0))
    local[:, 0] = rotations.normalize(rng.normal(size=(frames, 4)))
    local[:, list(PALM_BONES)] = rotations.identity_quat()
    quat_global = kinematics.local_to_global(local)
    return rotations.mirror_x(quat_global) if hand == "left" else quat_global


def blender_pose(rest, rest_axes, pose_quat, location=None):
    """Heads and tails ``(T, 16, 3)`` the way Blender evaluates a pose (unconnected bones, unit scale)."""
    frames = len(pose_quat)
    heads = rest[list(ARTICULATED_JOINTS)]
    tails = rest[ARTICULATED_TAIL]
    rest_matrix = np.tile(np.eye(4), (16, 1, 1))
    rest_matrix[:, :3, :3], rest_matrix[:, :3, 3] = rest_axes, heads
    channels = np.tile(np.eye(4), (frames, 16, 1, 1))
    channels[..., :3, :3] = rotations.to_matrix(pose_quat)
    if location is not None:
        channels[:, 0, :3, 3] = location
    posed = np.zeros((frames, 16, 4, 4))
    for bone, parent in enumerate(bone_space.ARTICULATED_PARENT):
        parent_part = np.eye(4) if parent < 0 else posed[:, parent] @ np.linalg.inv(rest_matrix[parent])
        posed[:, bone] = parent_part @ rest_matrix[bone] @ channels[:, bone]
    posed_heads = posed[..., :3, 3]
    along = np.linalg.norm(tails - heads, axis=-1)[None, :, None] * posed[..., :3, 1]
    return posed_heads, posed_heads + along


@pytest.mark.parametrize("hand", ["right", "left"])
def test_rest_axes_are_rotations_along_the_bones(hand):
    rest = rest_joints(hand)
    axes = bone_space.bone_rest_axes(rest, hand)
    # Rotating the joints rotates the axes with them (armature space is the rest frame turned by F).
    turned = bone_space.bone_rest_axes(bone_space.to_armature(rest), hand)
    assert np.allclose(turned, bone_space.ARMATURE_FROM_CAMERA @ axes, atol=1e-12)
    assert np.allclose(axes @ np.swapaxes(axes, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(axes), 1.0)
    directions = rest[ARTICULATED_TAIL] - rest[list(ARTICULATED_JOINTS)]
    assert np.allclose(axes[..., 1], directions / np.linalg.norm(directions, axis=-1, keepdims=True))


def test_flexion_axis_is_local_x_and_curls_into_the_palm():
    rest = rest_joints("right")
    axes = bone_space.bone_rest_axes(rest, "right")
    fingers = [a for a, joint in enumerate(ARTICULATED_JOINTS) if JOINTS[joint].finger not in (None, "thumb")]
    expected = np.cross([0.0, 1.0, 0.0], axes[fingers, :, 1])
    expected /= np.linalg.norm(expected, axis=-1, keepdims=True)
    assert np.allclose(axes[fingers, :, 0], expected, atol=1e-12)
    # A positive turn about local X moves every bone's tail towards the palm (−y), thumb included.
    curl = rotations.to_matrix(rotations.from_axis_angle(np.array([0.3, 0.0, 0.0])))
    moved = np.einsum("aij,jk,ak->ai", axes, curl, np.array([[0.0, 1.0, 0.0]] * 16)) - axes[..., 1]
    assert np.all(moved[:, 1] < 0.0)


def test_left_axes_are_blender_mirrors_of_the_right():
    right = bone_space.bone_rest_axes(rest_joints("right"), "right")
    left = bone_space.bone_rest_axes(rest_joints("left"), "left")
    assert np.allclose(left, bone_space.MIRROR_X @ right @ np.diag([-1.0, 1.0, 1.0]), atol=1e-12)


def test_parent_local_is_global_to_local_with_a_rigid_palm(rng):
    quat_global = random_pose(rng, 8, "right")
    expected = kinematics.global_to_local(quat_global)[..., ARTICULATED_ROTATION, :]
    assert np.max(rotations.angle_between(bone_space.parent_local(quat_global), expected)) < 1e-6


@pytest.mark.parametrize("hand", ["right", "left"])
def test_pose_values_reproduce_forward_kinematics(rng, hand):
    rest = rest_joints(hand)
    armature_rest = bone_space.to_armature(rest)
    axes = bone_space.bone_rest_axes(armature_rest, hand)
    quat_global = random_pose(rng, 50, hand)
    root = rng.normal(scale=0.2, size=(50, 3)) + np.array([0.0, 0.0, 0.6])
    pose = bone_space.pose_quaternions(quat_global, axes)
    location = bone_space.pose_locations(root, armature_rest[0], axes[0])
    heads, tails = blender_pose(armature_rest, axes, pose, location)
    fk = bone_space.to_armature(kinematics.forward_kinematics(quat_global, rest, root))
    assert np.max(np.abs(heads - fk[:, list(ARTICULATED_JOINTS)])) < 1e-12
    assert np.max(np.abs(tails - fk[:, ARTICULATED_TAIL])) < 1e-12


def test_pose_quaternions_are_continuous_and_sign_free(rng):
    quat_global = random_pose(rng, 40, "right")
    axes = bone_space.bone_rest_axes(rest_joints("right"), "right")
    flipped = quat_global * np.where(rng.uniform(size=(40, 21, 1)) < 0.5, -1.0, 1.0)
    pose = bone_space.pose_quaternions(flipped, axes)
    assert np.all(pose[0, :, 0] >= 0.0)
    assert np.all(np.sum(pose[1:] * pose[:-1], axis=-1) >= 0.0)
    assert np.max(rotations.angle_between(pose, bone_space.pose_quaternions(quat_global, axes))) < 1e-6


def test_camera_axes():
    c = bone_space.CAMERA_TO_BLENDER
    assert np.allclose(c @ c.T, np.eye(3)) and np.isclose(np.linalg.det(c), 1.0)
    assert np.allclose(c @ [0.0, 0.0, 1.0], [0.0, 1.0, 0.0])  # forward → Blender +Y
    assert np.allclose(c @ [0.0, -1.0, 0.0], [0.0, 0.0, 1.0])  # image up → Blender +Z
    rig = rotations.to_matrix(rotations.from_axis_angle(np.array([bone_space.RIG_EULER[0], 0.0, 0.0])))
    assert np.allclose(rig @ bone_space.ARMATURE_FROM_CAMERA, c)
