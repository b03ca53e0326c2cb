import math

import numpy as np
import pytest

from addon.core import rotations
from addon.core.key_plan import LOST_CONFIDENCE, KeySettings, lost_frames, plan_keys, stretches
from addon.core.key_reduction import (
    evaluate_curves,
    fit_keys,
    hermite_basis,
    location_deviation,
    rotation_deviation,
    sample_slopes,
)
from addon.inference.tracker import TrackerSettings

HALF_DEGREE = math.radians(0.5)


def turning_bone(frames, noise_degrees, seed=0):
    """``(frames, 4)`` a bone swinging and twisting smoothly, with random turns of about ``noise_degrees`` added."""
    rng = np.random.default_rng(seed)
    time = np.linspace(0.0, 1.0, frames)[:, None]
    swing = rotations.from_axis_angle(np.radians(60.0) * np.sin(2.0 * np.pi * time) * np.array([1.0, 0.0, 0.0]))
    twist = rotations.from_axis_angle(np.radians(25.0) * np.cos(3.0 * np.pi * time) * np.array([0.0, 1.0, 0.0]))
    jitter = rotations.from_axis_angle(rng.normal(scale=np.radians(noise_degrees) / math.sqrt(3), size=(frames, 3)))
    return rotations.make_continuous(rotations.multiply(rotations.multiply(swing, twist), jitter), axis=0)


def test_hermite_curves_meet_their_keys_with_their_slopes():
    assert np.allclose(hermite_basis(np.array([0.0, 1.0])), [[1, 0, 0, 0], [0, 0, 1, 0]])
    key_frames, values = np.array([2.0, 5.0, 11.0]), np.array([[1.0], [4.0], [-2.0]])
    slopes = np.array([[0.5], [0.0], [1.0]])
    at = np.array([0.0, 2.0, 3.5, 5.0, 11.0, 14.0])
    curve = evaluate_curves(key_frames, values, slopes, at)[:, 0]
    assert np.allclose(curve[[0, 1, 3, 4, 5]], [1.0, 1.0, 4.0, -2.0, -2.0])  # held outside the keys
    step = 1e-6
    derivative = (evaluate_curves(key_frames, values, slopes, np.array([5.0 + step]))[0, 0] - 4.0) / step
    assert derivative == pytest.approx(0.0, abs=1e-4)
    linear = evaluate_curves(key_frames, values, None, np.array([3.5, 8.0]))[:, 0]
    assert np.allclose(linear, [2.5, 1.0])


def test_sample_slopes_are_exact_on_a_parabola_with_uneven_frames():
    frames = np.array([0.0, 1.0, 3.0, 4.0, 7.0])
    values = (frames**2)[:, None]
    assert np.allclose(sample_slopes(frames, values)[1:-1, 0], 2.0 * frames[1:-1])


def test_a_smooth_rotation_needs_few_keys_and_stays_within_the_tolerance():
    frames = np.arange(1.0, 301.0)
    quats = turning_bone(300, 0.0)
    keys = fit_keys(frames, quats, HALF_DEGREE, rotation_deviation)
    curve = evaluate_curves(frames[keys.samples], keys.values, keys.slopes, frames)
    assert np.degrees(rotation_deviation(quats, curve).max()) <= 0.5
    assert keys.samples[0] == 0 and keys.samples[-1] == 299 and len(keys.samples) < 0.1 * len(frames)


def test_a_jittery_rotation_is_kept_within_the_tolerance_through_its_jitter():
    frames = np.arange(1.0, 121.0)
    quats = turning_bone(120, 0.3, seed=1)
    keys = fit_keys(frames, quats, HALF_DEGREE, rotation_deviation)
    curve = evaluate_curves(frames[keys.samples], keys.values, keys.slopes, frames)
    assert np.degrees(rotation_deviation(quats, curve).max()) <= 0.5
    # Keys run through the jitter rather than from sample to sample: fewer than through every other one.
    assert len(keys.samples) < 0.5 * len(frames)
    assert not np.allclose(keys.values, quats[keys.samples])


def test_a_location_with_a_jump_keeps_the_jump():
    frames = np.arange(0.0, 60.0)
    locations = np.zeros((60, 3))
    locations[30:, 2] = 0.05  # the wrist jumps 5 cm between two frames
    keys = fit_keys(frames, locations, 0.001, location_deviation)
    curve = evaluate_curves(frames[keys.samples], keys.values, keys.slopes, frames)
    assert location_deviation(locations, curve).max() <= 0.001
    assert {29, 30} <= set(keys.samples.tolist()) and len(keys.samples) <= 6


def test_lost_frames_are_bridged_and_listed():
    frames = np.arange(1.0, 41.0)
    quats = np.stack([turning_bone(40, 0.0, seed) for seed in range(3)], axis=1)
    locations = np.linspace(0.0, 0.1, 40)[:, None] * np.array([1.0, 0.0, 0.0])
    confidence = np.ones((40, 21))
    confidence[[0, 1, 17, 18, 19, 39]] = 0.1
    quats[17:20] = rotations.normalize(np.random.default_rng(2).normal(size=(3, 3, 4)))  # what DetNet gave there
    for reduce in (False, True):
        plan = plan_keys(frames, quats, locations, confidence, KeySettings(reduce=reduce))
        assert plan.lost == [(0, 1), (17, 19), (39, 39)]
        for keys in [*plan.rotations, plan.location]:
            assert not set(keys.samples.tolist()) & {0, 1, 17, 18, 19, 39}
        assert plan.rotation_deviation <= HALF_DEGREE and plan.location_deviation <= 0.001
        assert "6 frames without a hand, in 3 stretches, bridged" in plan.summary()
    assert len(plan.rotations[0].samples) < 34 and plan.keys < plan.samples
    every = plan_keys(frames, quats, None, confidence, KeySettings())
    assert [len(keys.samples) for keys in every.rotations] == [34, 34, 34] and every.rotation_deviation < 1e-6
    assert every.keys == 3 * 4 * 34 and every.samples == 3 * 4 * 40 and every.summary().startswith("a key on each")


def test_a_capture_without_any_hand_is_keyed_as_it_is():
    plan = plan_keys(np.arange(5.0), turning_bone(5, 0.0)[:, None], None, np.zeros((5, 21)), KeySettings())
    assert plan.lost == [] and len(plan.rotations[0].samples) == 5


def test_lost_frames_use_the_trackers_threshold():
    assert TrackerSettings().min_confidence == LOST_CONFIDENCE
    confidence = np.full((4, 21), 0.5)
    confidence[1] = LOST_CONFIDENCE - 0.01
    confidence[2] = LOST_CONFIDENCE + 0.01
    assert lost_frames(confidence).tolist() == [False, True, False, False]
    assert stretches(np.array([True, False, True, True])) == [(0, 0), (2, 3)] and stretches(np.zeros(3, bool)) == []


@pytest.mark.parametrize("field", ["rotation_tolerance", "location_tolerance"])
def test_key_settings_refuse_a_tolerance_of_zero(field):
    with pytest.raises(ValueError, match=field):
        KeySettings(**{field: 0.0})
