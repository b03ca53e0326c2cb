import numpy as np
import pytest

from addon.core import kinematics, rotations
from addon.core.hand_model import default_hand_model
from training.render.pose_sampler import FLEX, GESTURES, TWIST, PoseSampler, gesture_angles


@pytest.fixture(scope="module")
def sampler():
    return PoseSampler(default_hand_model())


def test_samples_respect_limits_and_are_deterministic(sampler):
    batch = sampler.sample(np.random.default_rng(4), 3000)
    low, high = sampler.limits[..., 0], sampler.limits[..., 1]
    assert np.all(batch.angles >= low - 1e-9) and np.all(batch.angles <= high + 1e-9)
    again = sampler.sample(np.random.default_rng(4), 3000)
    assert np.array_equal(batch.joints, again.joints)
    # Mixed gestures, blends and uniform poses cover the flexion range and carry twist.
    assert batch.angles[:, :, FLEX].std() > 15.0
    assert np.abs(batch.angles[:, :, TWIST]).max() > 1.0


def test_fk_of_samples_keeps_bone_lengths_and_global_rotation_is_uniform(sampler):
    batch = sampler.sample(np.random.default_rng(5), 2000)
    rest_lengths = np.linalg.norm(kinematics.bone_vectors(batch.rest_joints), axis=-1)
    assert np.allclose(np.linalg.norm(kinematics.bone_vectors(batch.joints), axis=-1), rest_lengths)
    assert np.allclose(kinematics.forward_kinematics(batch.quat_global, batch.rest_joints), batch.joints)
    # Palm bones are rigid with the wrist.
    for bone in (1, 5, 9, 13, 17):
        assert np.allclose(rotations.angle_between(batch.quat_global[:, bone], batch.quat_global[:, 0]), 0.0, atol=1e-6)
    # A uniform rotation sends the rest x axis anywhere: its mean direction is near zero.
    directions = rotations.rotate(batch.quat_global[:, 0], np.array([1.0, 0.0, 0.0]))
    assert np.linalg.norm(directions.mean(axis=0)) < 0.1


def posed_gesture(sampler, name):
    local = sampler.angles_to_local(gesture_angles(GESTURES[name])[None])
    return kinematics.forward_kinematics(kinematics.local_to_global(local), sampler.model.joint_template)[0]


def test_flexion_curls_fingers_towards_the_palm(sampler):
    flat, grasp, fist = (posed_gesture(sampler, name) for name in ("flat", "grasp", "fist"))
    for tip in (8, 12, 16, 20):
        # In the hand frame +y is dorsal: a half-closed hand puts the fingertips on the palm side.
        assert grasp[tip, 1] < flat[tip, 1] - 0.01
        # A fist folds them back towards the wrist.
        assert np.linalg.norm(fist[tip]) < np.linalg.norm(flat[tip]) - 0.05


def test_dip_follows_two_thirds_of_pip(sampler):
    angles = sampler.sample_angles(np.random.default_rng(6), 4000)
    index_pip, index_dip = angles[:, 4, FLEX], angles[:, 5, FLEX]
    slope = np.polyfit(index_pip, index_dip, 1)[0]
    assert 0.45 < slope < 0.85
