import numpy as np
import pytest

from addon.core import smoothing_spline
from addon.core.smoothing_spline import smooth, stiffness


def minimiser_of_the_objective(values, times, weights, cutoff):
    """The module docstring's objective, minimised as one dense least-squares problem: a row per weighted sample
    and a row per inner sample's second divided difference."""
    count, steps = len(times), np.diff(times)
    rows = [np.sqrt(weights)[:, None] * np.eye(count)]
    targets = [np.sqrt(weights)[:, None] * values.reshape(count, -1)]
    penalty = np.zeros((count - 2, count))
    for i in range(1, count - 1):
        before, after = steps[i - 1], steps[i]
        second = np.zeros(count)
        second[i - 1], second[i + 1] = 1.0 / before, 1.0 / after
        second[i] = -(1.0 / before + 1.0 / after)
        scale = stiffness(cutoff) * 0.5 * (before + after) / steps.mean()
        penalty[i - 1] = np.sqrt(scale) * 2.0 * second / (before + after)
    rows.append(penalty)
    targets.append(np.zeros((count - 2, targets[0].shape[1])))
    solution = np.linalg.lstsq(np.concatenate(rows), np.concatenate(targets), rcond=None)[0]
    return solution.reshape(values.shape)


def test_solves_the_stated_objective_on_irregular_times_with_uneven_weights():
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(1 / 40, 1 / 20, 80))
    values = np.cumsum(rng.normal(0.0, 0.2, (80, 2, 3)), axis=0)
    weights = rng.uniform(0.0, 2.0, 80)
    weights[10:20] = 0.0
    expected = minimiser_of_the_objective(values, times, weights, 1.5)
    assert np.allclose(smooth(values, times, weights, 1.5), expected, rtol=0, atol=1e-9)


def test_halves_the_cutoff_passes_slow_motion_and_removes_jitter_without_lag():
    times = np.arange(3000) / 30.0
    weights = np.ones(3000)

    def gain(frequency):
        wave = np.sin(2.0 * np.pi * frequency * times)
        return np.abs(smooth(wave, times, weights, 2.0)[500:2500]).max()

    assert gain(2.0) == pytest.approx(0.5, abs=0.02)
    assert gain(0.5) > 0.98 and gain(8.0) < 0.01
    swing = np.sin(2.0 * np.pi * 0.5 * times)
    smoothed = smooth(swing, times, weights, 2.0)
    assert np.argmax(smoothed[:60]) == np.argmax(swing[:60])


def test_samples_of_no_weight_are_bridged_from_their_neighbours():
    times = np.arange(60) / 30.0
    line = np.stack((3.0 * times - 1.0, -0.5 * times), axis=-1)
    captured = line.copy()
    captured[20:35] = np.random.default_rng(1).normal(0.0, 5.0, (15, 2))
    weights = np.ones(60)
    weights[20:35] = 0.0
    assert np.allclose(smooth(captured, times, weights, 2.0), line, rtol=0, atol=1e-9)


def test_smooths_in_place_and_refuses_what_it_cannot_solve():
    rng = np.random.default_rng(2)
    times, weights = np.arange(50) / 30.0, np.ones(50)
    values = rng.normal(size=(50, 21, 4))
    expected = smooth(values, times, weights, 2.0)
    assert smooth(values, times, weights, 2.0, out=values) is values
    assert np.array_equal(values, expected)
    assert np.array_equal(smooth(values[:2], times[:2], weights[:2], 2.0), values[:2])
    with pytest.raises(TypeError, match="C-contiguous float64"):
        smooth(values, times, weights, 2.0, out=np.empty((50, 4, 21)).transpose(0, 2, 1))
    with pytest.raises(ValueError, match="increase strictly"):
        smooth(values[:3], np.array([0.0, 1.0, 1.0]), weights[:3], 2.0)
    with pytest.raises(ValueError, match="two samples"):
        smooth(values, times, np.eye(50)[0], 2.0)
    with pytest.raises(ValueError, match="above 0 Hz"):
        stiffness(0.0)


@pytest.mark.parametrize("fps", [30.0, 240.0])
@pytest.mark.parametrize("cutoff", [0.1, 1.0, 2.5, 12.0])
def test_a_long_sequence_smoothed_a_window_at_a_time_equals_one_solve(monkeypatch, fps, cutoff):
    # Windows with settled margins, across gaps and light weights, in place or not: the whole solve to its rounding.
    rng = np.random.default_rng(3)
    count = 2500
    times = np.cumsum(rng.uniform(0.7, 1.3, count)) / fps
    values = np.cumsum(rng.normal(size=(count, 2, 3)), axis=0)
    weights = np.ones(count)
    weights[:40] = weights[600:900] = weights[1400:1410] = weights[-25:] = 0.0
    weights[2000:2100] = 0.3
    monkeypatch.setattr(smoothing_spline, "WINDOW_SAMPLES", 10**9)
    whole = smooth(values, times, weights, cutoff)
    monkeypatch.setattr(smoothing_spline, "WINDOW_SAMPLES", 97)
    windowed = smooth(values, times, weights, cutoff)
    in_place = values.copy()
    smooth(in_place, times, weights, cutoff, out=in_place)
    scale = np.abs(whole).max()
    assert np.abs(windowed - whole).max() < 1e-8 * scale and np.abs(in_place - whole).max() < 1e-8 * scale
    assert np.abs(whole - values).max() > 1e-3 * scale  # it smoothed
