import math

import numpy as np
import pytest

from addon.core import filters, kinematics, rotations, smoothing_spline
from addon.core.filters import (
    OneEuroSettings,
    cutoff_for_strength,
    for_strength,
    one_euro,
    one_euro_zero_phase,
    smooth_bone_rotations,
)


def reference_one_euro(samples, times, min_cutoff, beta, d_cutoff):
    """Casiez et al. 2012, written out for one scalar signal as the paper's pseudo-code states it."""

    def smoothing_factor(rate, cutoff):
        r = 2 * math.pi * cutoff / rate
        return r / (r + 1)

    x_hat, dx_hat, t_prev = samples[0], 0.0, times[0]
    out = [x_hat]
    for x, t in zip(samples[1:], times[1:], strict=True):
        rate = 1.0 / (t - t_prev)
        dx = (x - x_hat) * rate
        a_d = smoothing_factor(rate, d_cutoff)
        dx_hat = a_d * dx + (1 - a_d) * dx_hat
        a = smoothing_factor(rate, min_cutoff + beta * abs(dx_hat))
        x_hat = a * x + (1 - a) * x_hat
        t_prev = t
        out.append(x_hat)
    return np.array(out)


def test_matches_the_published_recurrence_on_a_noisy_chirp():
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(1 / 40, 1 / 20, 200))  # irregular sampling, 20-40 Hz
    signal = np.sin(2 * np.pi * (0.2 + 0.5 * times) * times) + rng.normal(0, 0.05, times.shape)
    settings = OneEuroSettings(min_cutoff=1.2, beta=0.7, d_cutoff=1.0)
    expected = reference_one_euro(list(signal), list(times), 1.2, 0.7, 1.0)
    assert np.allclose(one_euro(signal, times, settings), expected, rtol=0, atol=1e-12)

    # Every trailing element is its own channel: a (T, 2, 3) stack filters like six scalar signals.
    stack = signal[:, None, None] * rng.uniform(0.5, 3.0, (1, 2, 3)) + rng.normal(size=(1, 2, 3))
    filtered = one_euro(stack, times, settings)
    for i in range(2):
        for j in range(3):
            channel = reference_one_euro(list(stack[:, i, j]), list(times), 1.2, 0.7, 1.0)
            assert np.allclose(filtered[:, i, j], channel, rtol=0, atol=1e-12)


def test_smooths_jitter_and_follows_fast_motion():
    times = np.arange(120) / 30.0
    jitter = np.random.default_rng(1).normal(0, 0.1, 120)
    still = one_euro(jitter, times, OneEuroSettings(min_cutoff=1.0, beta=0.0))
    assert np.std(still[30:]) < 0.4 * np.std(jitter[30:])
    ramp = 10.0 * times  # fast, steady motion
    slow = one_euro(ramp, times, OneEuroSettings(min_cutoff=1.0, beta=0.0))
    adaptive = one_euro(ramp, times, OneEuroSettings(min_cutoff=1.0, beta=1.0))
    assert abs(ramp[-1] - adaptive[-1]) < 0.2 * abs(ramp[-1] - slow[-1])


def test_zero_phase_does_not_lag_and_filters_jitter_twice():
    times = np.arange(120) / 30.0
    settings = OneEuroSettings(min_cutoff=1.0, beta=0.0)
    motion = np.sin(2.0 * np.pi * 0.5 * times)  # a slow swing
    causal, both = one_euro(motion, times, settings), one_euro_zero_phase(motion, times, settings)
    lag = np.argmax(causal[30:90]) - np.argmax(motion[30:90])
    assert lag >= 3 and abs(np.argmax(both[30:90]) - np.argmax(motion[30:90])) <= 1
    assert np.abs(both - motion)[20:100].max() < 0.6 * np.abs(causal - motion)[20:100].max()
    jitter = np.random.default_rng(3).normal(0, 0.1, 120)
    assert np.std(one_euro_zero_phase(jitter, times, settings)[20:100]) < np.std(one_euro(jitter, times, settings)[20:])


def test_in_place_filtering_gives_the_new_arrays_values():
    # A long capture filters its joints in the arrays that hold them: the result must not depend on that.
    rng = np.random.default_rng(4)
    times = np.cumsum(rng.uniform(1 / 40, 1 / 20, 150))
    values = np.cumsum(rng.normal(0, 0.1, (150, 21, 3)), axis=0)
    settings = OneEuroSettings(min_cutoff=1.2, beta=0.7)
    for run in (one_euro, one_euro_zero_phase):
        expected = run(values, times, settings)
        in_place = values.copy()
        assert run(in_place, times, settings, out=in_place) is in_place
        assert np.array_equal(in_place, expected)
    zero_phase = one_euro_zero_phase(values, times, settings)
    backward = one_euro(one_euro(values, times, settings)[::-1], times[-1] - times[::-1], settings)[::-1]
    assert np.array_equal(zero_phase, backward)


def test_rejects_non_increasing_times():
    with pytest.raises(ValueError, match="increase strictly"):
        one_euro(np.zeros(3), np.array([0.0, 1.0, 1.0]), OneEuroSettings())


def test_bone_rotations_stay_unit_continuous_and_blind_to_signs():
    rng = np.random.default_rng(2)
    steps = rotations.from_axis_angle(rng.normal(0, 0.05, (90, 21, 3)))
    quats = np.empty((90, 21, 4))
    quats[0] = rotations.normalize(rng.normal(size=(21, 4)))
    for t in range(1, 90):
        quats[t] = rotations.multiply(steps[t], quats[t - 1])
    flipped = quats * np.where(rng.uniform(size=(90, 21, 1)) < 0.3, -1.0, 1.0)  # random signs: same rotations
    times, found = np.arange(90) / 30.0, np.ones(90, dtype=bool)
    filtered = smooth_bone_rotations(flipped.copy(), times, found, filters.ROTATION_CUTOFF)
    assert np.allclose(np.linalg.norm(filtered, axis=-1), 1.0, atol=1e-12)
    assert np.all(np.sum(filtered[1:] * filtered[:-1], axis=-1) >= 0.0)
    # Close to the unfiltered rotations (it smooths, it does not drift) and identical whatever the signs.
    assert np.degrees(rotations.angle_between(filtered, quats)).max() < 15.0
    unflipped = smooth_bone_rotations(quats.copy(), times, found, filters.ROTATION_CUTOFF)
    assert rotations.angle_between(filtered, unflipped).max() < 1e-6

    constant = np.broadcast_to(quats[0], (30, 21, 4)) * np.where(np.arange(30) % 2, -1.0, 1.0)[:, None, None]
    held = smooth_bone_rotations(constant.copy(), times[:30], found[:30], filters.ROTATION_CUTOFF)
    assert np.degrees(rotations.angle_between(held, quats[0])).max() < 1e-4


def test_frames_without_a_hand_are_bridged_by_their_neighbours():
    # The wrist turns steadily; on frames 0-4 and 40-49 the hand is lost and the rotations are wild. Inside, the
    # spline runs through the gap from the frames around it; before the first frame with a hand it holds that one.
    times = np.arange(90) / 30.0
    rng = np.random.default_rng(7)
    local = np.tile(rotations.from_axis_angle(rng.normal(0.0, 0.3, (1, 21, 3))), (90, 1, 1))
    local[:, 0] = rotations.from_axis_angle(0.8 * times[:, None] * np.array([0.0, 0.0, 1.0]))
    truth = kinematics.local_to_global(local)
    found = np.ones(90, dtype=bool)
    found[:5] = found[40:50] = False
    captured = truth.copy()
    captured[~found] = rotations.normalize(rng.normal(size=(15, 21, 4)))
    smoothed = smooth_bone_rotations(captured, times, found, filters.ROTATION_CUTOFF)
    assert np.degrees(rotations.angle_between(smoothed[5:], truth[5:])).max() < 0.1
    assert np.degrees(rotations.angle_between(smoothed[:5], smoothed[5])).max() < 1e-4


def test_strength_scales_cutoffs_by_decades():
    base = OneEuroSettings(min_cutoff=2.0, beta=0.4, d_cutoff=1.0)
    assert for_strength(base, 0.0) is None
    assert for_strength(base, filters.DEFAULT_SMOOTH) == base
    strong, weak = for_strength(base, 1.0), for_strength(base, 0.25)
    assert strong.min_cutoff == pytest.approx(0.2) and strong.beta == pytest.approx(0.04)
    assert weak.min_cutoff == pytest.approx(2.0 * 10**0.5) and weak.d_cutoff == 1.0
    with pytest.raises(ValueError, match="\\[0, 1\\]"):
        for_strength(base, 1.5)
    assert cutoff_for_strength(2.0, 0.0) is None
    assert cutoff_for_strength(2.0, filters.DEFAULT_SMOOTH) == 2.0
    assert cutoff_for_strength(2.0, 1.0) == pytest.approx(0.2) and cutoff_for_strength(2.0, 0.25) == pytest.approx(
        2.0 * 10**0.5
    )


def test_bone_rotations_are_smoothed_relative_to_their_parents():
    # The fingers bend slowly relative to a wrist that jitters. Smoothed parent-relative, the bends come through
    # almost untouched; smoothed as independent global rotations, each finger would keep some of the wrist's jitter.
    rng = np.random.default_rng(6)
    times, found = np.arange(90) / 30.0, np.ones(90, dtype=bool)
    bend = 0.6 * np.sin(2.0 * np.pi * 0.3 * times)[:, None, None] * np.array([1.0, 0.0, 0.0])
    local = rotations.from_axis_angle(rng.normal(0.0, 0.4, (1, 21, 3)) + bend)
    local[:, 0] = rotations.from_axis_angle(rng.normal(0.0, 0.05, (90, 3)) + np.array([0.0, 0.0, 1.0]))
    quat_global = kinematics.local_to_global(local)
    each_global = rotations.make_continuous(quat_global, axis=0)
    independent = rotations.normalize(smoothing_spline.smooth(each_global, times, found, filters.ROTATION_CUTOFF))
    filtered = smooth_bone_rotations(quat_global.copy(), times, found, filters.ROTATION_CUTOFF)
    inner = slice(15, 75)  # away from the ends, where any smoother of a bend flattens it a little
    fingers = rotations.angle_between(kinematics.global_to_local(filtered)[inner, 1:], local[inner, 1:])
    kept_jitter = rotations.angle_between(kinematics.global_to_local(independent)[inner, 1:], local[inner, 1:])
    assert np.degrees(fingers).max() < 0.05 and fingers.mean() < 0.35 * kept_jitter.mean()
    wrist = rotations.angle_between(filtered[:, 0], quat_global[:, 0])
    assert 0.0 < wrist.mean() < rotations.angle_between(quat_global[1:, 0], quat_global[:-1, 0]).mean()
    assert np.allclose(np.linalg.norm(filtered, axis=-1), 1.0) and np.all(np.sum(filtered[1:] * filtered[:-1], -1) >= 0)
