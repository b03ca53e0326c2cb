import numpy as np
import pytest

from addon.core.hand_model import default_hand_model
from addon.core.kinematics import forward_kinematics, normalize_joints
from addon.core.rotations import normalize
from addon.core.shape_fit import (
    ShapeFitSettings,
    bone_length_ratios,
    fit_shape,
    fit_shape_to_sequence,
    sequence_bone_ratios,
)


@pytest.fixture(scope="module")
def model():
    return default_hand_model()


def test_recovers_bone_ratios_of_random_shapes(model):
    rng = np.random.default_rng(5)
    worst = 0.0
    for beta in np.clip(rng.normal(size=(20, 10)), -2.5, 2.5):
        target = bone_length_ratios(model.rest_joints(beta))
        fitted = fit_shape(model, target)
        error = np.abs(bone_length_ratios(model.rest_joints(fitted)) / target - 1.0)
        worst = max(worst, float(error.max()))
    assert worst < 0.01


def test_beta_zero_ratios_give_beta_near_zero(model):
    beta = fit_shape(model, bone_length_ratios(model.joint_template))
    assert np.linalg.norm(beta) < 0.05


def test_sequence_fit_ignores_unconfident_outliers(model):
    rng = np.random.default_rng(6)
    beta = rng.normal(size=10)
    frames = 200
    poses = normalize(np.tile([1.0, 0, 0, 0], (frames, 21, 1)) + rng.normal(scale=0.2, size=(frames, 21, 4)))
    joints = normalize_joints(forward_kinematics(poses, model.rest_joints(beta)))
    confidence = np.ones((frames, 21))
    # A third of the frames are garbage but flagged unconfident.
    bad = rng.random(frames) < 0.33
    joints[bad] += rng.normal(scale=0.5, size=(bad.sum(), 21, 3))
    confidence[bad] = 0.05
    target = bone_length_ratios(model.rest_joints(beta))
    assert np.allclose(sequence_bone_ratios(joints, confidence), target, rtol=1e-9)
    fitted = fit_shape_to_sequence(model, joints, confidence, ShapeFitSettings())
    assert np.max(np.abs(bone_length_ratios(model.rest_joints(fitted)) / target - 1.0)) < 0.01
    # Without the confidences the median still resists a minority of outliers better than the mean.
    unweighted = sequence_bone_ratios(joints)
    mean = bone_length_ratios(joints).mean(axis=0)
    assert np.abs(unweighted - target).max() < np.abs(mean - target).max()


def test_implausible_ratios_give_a_bounded_shape(model):
    # Fingers three times too long for any hand in the shape space.
    target = bone_length_ratios(model.joint_template) * 3.0
    beta = fit_shape(model, target, ShapeFitSettings(beta_limit=3.0))
    assert np.all(np.abs(beta) <= 3.0) and np.isclose(np.abs(beta).max(), 3.0)
