import numpy as np
import pytest

from addon.core import kinematics, rotations
from addon.core.skeleton import ARTICULATED_JOINTS, PARENTS, ROOT_JOINT


@pytest.fixture
def rng():
    return np.random.default_rng(11)


def random_rest_joints(rng):
    joints = np.zeros((21, 3))
    for joint in range(1, 21):
        joints[joint] = joints[PARENTS[joint]] + rng.normal(scale=0.03, size=3)
    return joints


def random_global(rng, shape):
    return rotations.normalize(rng.normal(size=(*shape, 21, 4)))


def test_global_local_round_trip(rng):
    quat_global = random_global(rng, (64,))
    local = kinematics.global_to_local(quat_global)
    back = kinematics.local_to_global(local)
    assert np.max(rotations.angle_between(back, quat_global)) < 1e-6
    assert np.allclose(np.abs(np.sum(back * quat_global, axis=-1)), 1.0, atol=1e-12)


def test_fk_keeps_bone_lengths_and_identity_is_rest(rng):
    rest = random_rest_joints(rng)
    posed = kinematics.forward_kinematics(random_global(rng, (32,)), rest, root_position=rng.normal(size=(32, 3)))
    rest_lengths = np.linalg.norm(kinematics.bone_vectors(rest), axis=-1)
    assert np.allclose(np.linalg.norm(kinematics.bone_vectors(posed), axis=-1), rest_lengths, atol=1e-12)
    assert np.allclose(kinematics.forward_kinematics(rotations.identity_quat((21,)), rest), rest)


def test_fk_of_one_local_rotation_moves_only_that_chain(rng):
    rest = random_rest_joints(rng)
    local = rotations.identity_quat((21,))
    local[6] = rotations.from_axis_angle(np.array([0.0, 0.0, 0.5]))  # index PIP bone turns at the MCP
    posed = kinematics.forward_kinematics(kinematics.local_to_global(local), rest)
    moved = np.flatnonzero(np.linalg.norm(posed - rest, axis=-1) > 1e-12)
    assert moved.tolist() == [6, 7, 8]
    expected_pip = rest[5] + rotations.rotate(local[6], rest[6] - rest[5])
    assert np.allclose(posed[6], expected_pip)


def test_normalised_joints_and_iknet_input(rng):
    rest = random_rest_joints(rng)
    camera = rotations.rotate(random_global(rng, ())[0], rest) * 2.5 + np.array([0.1, -0.2, 0.6])
    x = kinematics.normalize_joints(camera)
    assert np.allclose(x[ROOT_JOINT], 0.0)
    assert np.isclose(kinematics.reference_length(x), 1.0)
    features = kinematics.iknet_input(camera[None], rest)
    assert features.shape == (1, 84, 3)
    assert np.allclose(features[0, :21], x)
    assert np.allclose(np.linalg.norm(features[0, 22:42], axis=-1), 1.0)
    assert np.allclose(features[0, 21], 0.0)
    assert np.allclose(features[0, 42:63], kinematics.normalize_joints(rest))


def test_skinning_identity_and_rigid_motion(rng):
    rest = random_rest_joints(rng)
    vertices = rng.normal(scale=0.05, size=(200, 3))
    weights = rng.random((200, 16))
    weights /= weights.sum(axis=1, keepdims=True)
    identity = rotations.identity_quat((21,))
    assert np.allclose(kinematics.skin_vertices(vertices, weights, identity, rest, rest), vertices)
    # One global rotation for every bone is a rigid motion of the whole mesh.
    turn = np.broadcast_to(rotations.from_axis_angle(np.array([0.3, -0.4, 1.1])), (21, 4))
    offset = np.array([0.2, 0.0, -0.1])
    posed_joints = kinematics.forward_kinematics(turn, rest, offset)
    skinned = kinematics.skin_vertices(vertices, weights, turn, rest, posed_joints)
    assert np.allclose(skinned, rotations.rotate(turn[0], vertices) + offset)


def test_skinning_moves_vertices_with_their_joint(rng):
    rest = random_rest_joints(rng)
    local = rotations.identity_quat((21,))
    local[10] = rotations.from_axis_angle(np.array([0.0, 0.7, 0.0]))  # middle PIP bone, at the middle MCP
    quat_global = kinematics.local_to_global(local)
    posed_joints = kinematics.forward_kinematics(quat_global, rest)
    weights = np.zeros((1, 16))
    weights[0, ARTICULATED_JOINTS.index(9)] = 1.0
    vertex = rest[9] + np.array([[0.01, 0.002, 0.0]])
    skinned = kinematics.skin_vertices(vertex, weights, quat_global, rest, posed_joints)
    assert np.allclose(skinned, rest[9] + rotations.rotate(local[10], vertex - rest[9]))


def test_hand_frame_undoes_a_rigid_motion(rng):
    rest = random_rest_joints(rng)
    origin, axes = kinematics.hand_frame(rest)
    canonical = (rest - origin) @ axes.T
    turn = rotations.from_axis_angle(np.array([1.0, 2.0, -0.5]))
    moved = rotations.rotate(turn, rest) + np.array([1.0, 2.0, 3.0])
    moved_origin, moved_axes = kinematics.hand_frame(moved)
    assert np.allclose((moved - moved_origin) @ moved_axes.T, canonical)
    assert np.allclose(canonical[0], 0.0) and np.allclose(canonical[9, 1:], 0.0)
    assert np.isclose(np.linalg.det(axes), 1.0)
