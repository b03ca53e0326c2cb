import numpy as np

from addon.core import analytic_ik, kinematics, rotations
from addon.core.hand_model import default_hand_model
from training.render.pose_sampler import PoseSampler


def test_swing_ik_reproduces_clean_joints_and_the_wrist_rotation():
    model = default_hand_model()
    batch = PoseSampler(model).sample(np.random.default_rng(8), 500)
    quat = analytic_ik.swing_ik(batch.joints, batch.rest_joints)
    assert np.allclose(kinematics.forward_kinematics(quat, batch.rest_joints), batch.joints, atol=1e-9)
    assert np.max(rotations.angle_between(quat[:, 0], batch.quat_global[:, 0])) < 1e-6
    # Twist is unobservable, so rotations differ from the truth by the twist the sampler added.
    error = np.degrees(rotations.angle_between(quat, batch.quat_global))
    assert 0.5 < error.mean() < 15.0


def test_rigid_rotation_recovers_a_known_turn():
    rng = np.random.default_rng(9)
    points = rng.normal(size=(6, 3))
    turn = rotations.normalize(rng.normal(size=4))
    found = analytic_ik.rigid_rotation(points, rotations.rotate(turn, points) + 3.0)
    assert rotations.angle_between(found, turn) < 1e-6
