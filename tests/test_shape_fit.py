import math

import numpy as np
import pytest

from addon.core import frame_blocks
from addon.core.hand_model import default_hand_model
from addon.core.kinematics import forward_kinematics, normalize_joints
from addon.core.rotations import normalize
from addon.core.shape_fit import (
    ShapeFitSettings,
    bone_length_ratios,
    fit_shape,
    fit_shape_to_sequence,
    sequence_bone_ratios,
    weighted_median,
)

EXACT = ShapeFitSettings(ratio_error=1e-4, outlier_scale=math.inf)
"""Ratios taken as exact: the prior only settles the directions ratios cannot see."""


@pytest.fixture(scope="module")
def model():
    return default_hand_model()


def posed_sequence(model, beta, frames, rng):
    """``(frames, 21, 3)`` DetNet-frame joints of the hand at ``beta`` in random poses."""
    poses = normalize(np.tile([1.0, 0, 0, 0], (frames, 21, 1)) + rng.normal(scale=0.2, size=(frames, 21, 4)))
    return normalize_joints(forward_kinematics(poses, model.rest_joints(beta)))


def test_exact_ratios_of_random_shapes_are_recovered(model):
    rng = np.random.default_rng(5)
    worst = 0.0
    for beta in np.clip(rng.normal(size=(20, 10)), -2.5, 2.5):
        target = bone_length_ratios(model.rest_joints(beta))
        fitted = fit_shape(model, target, EXACT)
        error = np.abs(bone_length_ratios(model.rest_joints(fitted)) / target - 1.0)
        worst = max(worst, float(error.max()))
    assert worst < 0.01


def test_average_ratios_give_the_average_hand(model):
    beta = fit_shape(model, bone_length_ratios(model.joint_template))
    assert np.linalg.norm(beta) < 1e-6


def test_biased_ratios_of_the_average_hand_stay_a_plausible_hand(model):
    # DetNet-like errors (the shipped one's on the sample): a few percent on every bone, the ring and little
    # fingertips a tenth and a quarter short.
    rng = np.random.default_rng(7)
    bias = rng.normal(scale=0.04, size=19)
    bias[[14, 18]] -= (0.1, 0.25)
    target = bone_length_ratios(model.joint_template) * (1.0 + bias)
    unregularised = fit_shape(model, target, ShapeFitSettings(ratio_error=1e-3, outlier_scale=math.inf))
    fitted = fit_shape(model, target)
    assert np.abs(unregularised).max() > 2.0
    assert np.abs(fitted).max() <= 1.0 and np.abs(fitted).mean() <= 0.5


def test_weighted_median_follows_the_weights():
    values = np.array([[1.0, 1.0], [2.0, 2.0], [10.0, 10.0]])
    weights = np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 5.0]])
    assert np.allclose(weighted_median(values, weights), [2.0, 10.0])
    assert np.allclose(weighted_median(values[:2], weights[:2]), [1.5, 1.5])  # midway, as the ordinary median
    assert np.allclose(weighted_median(values, np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])), [1.0, 6.0])


def test_sequence_fit_ignores_unconfident_outliers(model):
    rng = np.random.default_rng(6)
    beta = rng.normal(size=10)
    frames = 200
    joints = posed_sequence(model, beta, frames, rng)
    confidence = np.ones((frames, 21))
    # A third of the frames are garbage but flagged unconfident.
    bad = rng.random(frames) < 0.33
    joints[bad] += rng.normal(scale=0.5, size=(bad.sum(), 21, 3))
    confidence[bad] = 0.05
    target = bone_length_ratios(model.rest_joints(beta))
    ratios = sequence_bone_ratios(joints, confidence)
    assert np.allclose(ratios.ratios, target, rtol=1e-9)
    assert np.allclose(ratios.frames, frames - bad.sum()) and np.allclose(ratios.spread, 0.0, atol=1e-9)
    fitted = fit_shape_to_sequence(model, joints, confidence, EXACT)
    assert np.max(np.abs(bone_length_ratios(model.rest_joints(fitted)) / target - 1.0)) < 0.01
    # Without the confidences the median still resists a minority of outliers better than the mean.
    unweighted = sequence_bone_ratios(joints).ratios
    mean = bone_length_ratios(joints).mean(axis=0)
    assert np.abs(unweighted - target).max() < np.abs(mean - target).max()


def test_confident_frames_outweigh_doubtful_ones(model):
    rng = np.random.default_rng(8)
    short, long = np.zeros(10), np.zeros(10)
    short[1], long[1] = 2.0, -2.0  # β1 changes the fingers' ratios the most
    joints = np.concatenate((posed_sequence(model, short, 30, rng), posed_sequence(model, long, 20, rng)))
    confidence = np.concatenate((np.full((30, 21), 0.35), np.full((20, 21), 0.95)))
    ratios = sequence_bone_ratios(joints, confidence)
    assert np.allclose(ratios.ratios, bone_length_ratios(model.rest_joints(long)), rtol=1e-9)
    # The doubtful majority still counts: a plain median would side with it.
    assert np.allclose(sequence_bone_ratios(joints).ratios, bone_length_ratios(model.rest_joints(short)), rtol=1e-9)
    assert np.all(ratios.frames < 50) and np.all(ratios.frames > 20)


def test_spread_of_the_frames_widens_the_error_of_few_frames(model):
    rng = np.random.default_rng(9)
    joints = posed_sequence(model, np.zeros(10), 400, rng) + rng.normal(scale=0.02, size=(400, 21, 3))
    many = sequence_bone_ratios(joints).relative_error(0.05)
    few = sequence_bone_ratios(joints[:4]).relative_error(0.05)
    assert np.all(many >= 0.05) and np.all(many < 0.06) and few.mean() > 1.1 * many.mean()


def test_no_frames_give_the_average_hand(model):
    assert np.array_equal(fit_shape_to_sequence(model, np.zeros((0, 21, 3)), np.zeros((0, 21))), np.zeros(10))


def test_implausible_ratios_give_a_bounded_shape(model):
    # Fingers three times too long for any hand in the shape space.
    target = bone_length_ratios(model.joint_template) * 3.0
    beta = fit_shape(model, target, ShapeFitSettings(ratio_error=1e-3, outlier_scale=math.inf, beta_limit=3.0))
    assert np.all(np.abs(beta) <= 3.0) and np.isclose(np.abs(beta).max(), 3.0)


@pytest.mark.parametrize("field", ["ratio_error", "outlier_scale"])
def test_settings_refuse_a_scale_of_zero(field):
    with pytest.raises(ValueError, match=field):
        ShapeFitSettings(**{field: 0.0})


def test_a_sequence_read_a_few_frames_at_a_time_gives_the_ratios_of_one_pass(model, monkeypatch):
    rng = np.random.default_rng(10)
    joints = posed_sequence(model, rng.normal(size=10), 60, rng) + rng.normal(scale=0.03, size=(60, 21, 3))
    confidence = rng.uniform(0.1, 1.0, size=(60, 21))
    whole = sequence_bone_ratios(joints, confidence)
    monkeypatch.setattr(frame_blocks, "BLOCK_FRAMES", 7)
    blocked = sequence_bone_ratios(joints, confidence)
    for name in ("ratios", "spread", "frames"):
        assert np.array_equal(getattr(blocked, name), getattr(whole, name))
