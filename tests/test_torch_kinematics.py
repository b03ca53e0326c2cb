import numpy as np
import torch

from addon.core import kinematics, rotations
from training.models import torch_kinematics


def random_quats(rng, shape):
    return rotations.normalize(rng.normal(size=(*shape, 4)))


def test_quaternion_ops_match_core():
    rng = np.random.default_rng(0)
    a, b = random_quats(rng, (50,)), random_quats(rng, (50,))
    vectors = rng.normal(size=(50, 3))
    ta, tb = torch.from_numpy(a), torch.from_numpy(b)
    assert np.allclose(torch_kinematics.quat_multiply(ta, tb).numpy(), rotations.multiply(a, b))
    assert np.allclose(torch_kinematics.quat_conjugate(ta).numpy(), rotations.conjugate(a))
    assert np.allclose(
        torch_kinematics.quat_rotate(ta, torch.from_numpy(vectors)).numpy(), rotations.rotate(a, vectors)
    )
    recovered = torch_kinematics.matrix_to_quat(torch.from_numpy(rotations.to_matrix(a))).numpy()
    assert np.allclose(rotations.angle_between(recovered, a), 0.0, atol=1e-6)


def test_fk_and_hand_frame_match_core():
    rng = np.random.default_rng(1)
    rest = np.cumsum(rng.normal(scale=0.03, size=(8, 21, 3)), axis=1)
    quat = random_quats(rng, (8, 21))
    torch_fk = torch_kinematics.forward_kinematics(torch.from_numpy(quat), torch.from_numpy(rest)).numpy()
    assert np.allclose(torch_fk, kinematics.forward_kinematics(quat, rest))
    _, axes = kinematics.hand_frame(rest)
    assert np.allclose(torch_kinematics.hand_frame_axes(torch.from_numpy(rest)).numpy(), axes)
