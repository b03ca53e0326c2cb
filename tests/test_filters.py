import numpy as np
import pytest

from addon.core import filters, kinematics, rotations, smoothing_spline
from addon.core.filters import cutoff_for_strength, smooth_bone_rotations, smooth_track, smooth_wrist_position


def test_a_track_is_smoothed_and_its_frames_without_a_hand_bridged():
    # Joints on a slow swing with jitter; on frames 0-4 and 40-49 the hand is lost and the values are wild.
    rng = np.random.default_rng(1)
    times = np.arange(120) / 30.0
    swing = np.sin(2.0 * np.pi * 0.5 * times)[:, None, None] * rng.normal(size=(1, 21, 3))
    captured = swing + rng.normal(0.0, 0.05, swing.shape)
    found = np.ones(120, dtype=bool)
    found[:5] = found[40:50] = found[115:] = False
    captured[~found] = rng.normal(0.0, 10.0, (20, 21, 3))
    smoothed = smooth_track(captured, times, found, filters.JOINT_CUTOFF)
    assert smoothed is captured
    error, jitter = np.abs(smoothed - swing)[5:115], 0.05
    assert error[found[5:115]].mean() < 0.5 * jitter and error[35:45].max() < 4 * jitter  # bridged, not wild
    assert np.array_equal(smoothed[:5], np.broadcast_to(smoothed[5], (5, 21, 3)))
    assert np.array_equal(smoothed[115:], np.broadcast_to(smoothed[114], (5, 21, 3)))


def test_a_single_frame_with_a_hand_is_held_and_short_takes_pass_through():
    values = np.random.default_rng(2).normal(size=(30, 21, 2))
    found = np.zeros(30, dtype=bool)
    found[12] = True
    held = smooth_track(values.copy(), np.arange(30) / 30.0, found, filters.PIXEL_CUTOFF)
    assert np.array_equal(held, np.broadcast_to(values[12], values.shape))
    for count in (0, 1, 2):
        short = values[:count].copy()
        assert np.array_equal(smooth_track(short, np.arange(count) / 30.0, np.ones(count, bool), 2.0), values[:count])
    with pytest.raises(ValueError, match="bool"):
        smooth_track(values.copy(), np.arange(30) / 30.0, np.ones(30), filters.PIXEL_CUTOFF)


def test_the_wrist_keeps_its_motion_across_the_image_while_its_depth_is_steadied():
    # The wrist sweeps across the image at 2 Hz, 40 cm away; a single view reads its depth with 2 cm of jitter.
    rng = np.random.default_rng(3)
    times, found = np.arange(300) / 30.0, np.ones(300, dtype=bool)
    depth = 0.4 + 0.02 * np.sin(2.0 * np.pi * 0.2 * times)
    ray = np.stack((0.3 * np.sin(2.0 * np.pi * 2.0 * times), 0.1 * np.cos(2.0 * np.pi * 0.5 * times)), axis=-1)
    truth = np.concatenate((ray * depth[:, None], depth[:, None]), axis=-1)
    read_depth = depth + rng.normal(0.0, 0.02, 300)
    captured = np.concatenate((ray * read_depth[:, None], read_depth[:, None]), axis=-1)
    smoothed = smooth_wrist_position(captured.copy(), times, found, filters.RAY_CUTOFF, filters.DEPTH_CUTOFF)
    inner = slice(30, 270)
    assert np.abs(smoothed - truth)[inner, 2].mean() < 0.3 * np.abs(captured - truth)[inner, 2].mean()
    # Smoothed as one signal at the depth's cut-off, the sweep would all but vanish; apart, it is kept.
    assert np.abs(smoothed[inner, 0]).max() > 0.85 * np.abs(truth[inner, 0]).max()
    together = smoothing_spline.smooth(captured, times, np.ones(300), filters.DEPTH_CUTOFF)
    assert np.abs(together[inner, 0]).max() < 0.2 * np.abs(truth[inner, 0]).max()
    # A wrist placed behind the camera on one frame (read wrongly) is bridged, not taken near the lens.
    behind = captured.copy()
    behind[150] = (0.05, 0.0, -0.3)
    bridged = smooth_wrist_position(behind, times, found, filters.RAY_CUTOFF, filters.DEPTH_CUTOFF)
    assert np.abs(bridged - smoothed)[inner].max() < 0.01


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
    assert cutoff_for_strength(2.0, 0.0) is None
    assert cutoff_for_strength(2.0, filters.DEFAULT_SMOOTH) == 2.0
    assert cutoff_for_strength(2.0, 1.0) == pytest.approx(0.2)
    assert cutoff_for_strength(2.0, 0.25) == pytest.approx(2.0 * 10**0.5)
    with pytest.raises(ValueError, match="\\[0, 1\\]"):
        cutoff_for_strength(2.0, 1.5)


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
