"""Fewer keys for editable curves: Bézier keys, as few as keep a channel's curves within a tolerance (no bpy).

A capture has one sample per frame on every channel. An animator edits curves with few keys, so a reduced channel
(``key_plan``) gets Bézier keys, as few as keep its curves within a tolerance of every sample: an angle for a bone's
rotation (its four quaternion curves share their keys; the angle is that between the sampled rotation and the curves'
quaternion, normalised as Blender does before posing), a distance for a location (its three curves share their keys;
the distance is Euclidean).

**The curves.** Each key has a value and one slope per curve; a segment's handles sit a third of the way to the
neighbouring keys along that slope, so between keys ``f_0`` and ``f_1`` Blender's Bézier is the cubic Hermite
``y(f) = H_00(t) y_0 + H_10(t) h s_0 + H_01(t) y_1 + H_11(t) h s_1`` with ``h = f_1 − f_0``, ``t = (f − f_0) / h``
(the handles' x at thirds make x(t) linear, so y is a cubic in the frame), and its handles are aligned (one slope on
both sides: the curve is smooth through its keys, as an animator's is). Before the first key and after the last the
value is held (Blender's constant extrapolation).

**The fit** (``fit_keys``) goes forward from the first sample. A key's value and slope are fitted, not copied from
the sample: the curve runs through the middle of the capture's jitter rather than from one noisy sample to the next.
From a key (its value and slope fixed by the segment before), the next key is the farthest sample ``j`` for which the
least-squares fit of the key at ``j`` (value and slope; its slope drawn weakly towards the samples' own slope there)
keeps every sample since within the tolerance (searched by doubling, then bisection; each segment kept is checked at
every sample it spans, so the result is within the tolerance whatever the curve; the next sample always is, exactly).
Values are checked as Blender stores them, in float32.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import rotations

SLOPE_PRIOR = 1.0
"""Weight of a fitted key's slope being the samples' own slope there, as a sample's (per ``h² s²``)."""
_CHECK_MARGIN = 1.0 - 1e-4
"""The fit aims this far inside the tolerance, so that rounding in Blender's evaluation cannot cross it."""

Deviation = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``(N, C)`` sampled values, ``(N, C)`` curve values → ``(N,)`` deviation of each sample."""


@dataclass(frozen=True)
class ChannelKeys:
    """The keys of one channel (a bone's four quaternion curves, or the three location curves).

    Attributes:
        samples: ``(K,)`` increasing indices of the samples the keys sit on.
        values: ``(K, C)`` key values, one column per curve.
        slopes: ``(K, C)`` each key's slope (value per frame) for Bézier keys, ``None`` for linear keys.
    """

    samples: np.ndarray
    values: np.ndarray
    slopes: np.ndarray | None

    def evaluate(self, frames: np.ndarray, at: np.ndarray) -> np.ndarray:
        """``(N, C)`` the curves' values at ``(N,)`` frames ``at``, for keys on the samples' ``(T,)`` ``frames``."""
        key_frames = np.asarray(frames, dtype=np.float64)[self.samples]
        return evaluate_curves(key_frames, self.values, self.slopes, np.asarray(at, dtype=np.float64))


def rotation_deviation(sampled: np.ndarray, curve: np.ndarray) -> np.ndarray:
    """``(N,)`` angle (radians) between ``(N, 4)`` unit quaternions and ``(N, 4)`` curve quaternions (any norm)."""
    relative = rotations.multiply(rotations.conjugate(sampled), curve)
    return 2.0 * np.arctan2(np.linalg.norm(relative[:, 1:], axis=-1), np.abs(relative[:, 0]))


def location_deviation(sampled: np.ndarray, curve: np.ndarray) -> np.ndarray:
    """``(N,)`` Euclidean distance between ``(N, C)`` sampled and curve locations."""
    return np.linalg.norm(sampled - curve, axis=-1)


def hermite_basis(t: np.ndarray) -> np.ndarray:
    """``(N, 4)`` cubic Hermite weights ``H_00, H_10, H_01, H_11`` at ``(N,)`` segment fractions ``t``."""
    t2, t3 = t * t, t * t * t
    return np.stack((2.0 * t3 - 3.0 * t2 + 1.0, t3 - 2.0 * t2 + t, 3.0 * t2 - 2.0 * t3, t3 - t2), axis=-1)


def evaluate_curves(
    key_frames: np.ndarray, values: np.ndarray, slopes: np.ndarray | None, at: np.ndarray
) -> np.ndarray:
    """``(N, C)`` curves through ``(K,)`` key frames with ``(K, C)`` values (and slopes, else linear) at ``(N,)``
    frames, held constant outside the keys (the module docstring's curves)."""
    inside = np.clip(at, key_frames[0], key_frames[-1])
    if len(key_frames) == 1:
        return np.broadcast_to(values[0], (len(at), values.shape[1])).copy()
    segment = np.clip(np.searchsorted(key_frames, inside, side="right") - 1, 0, len(key_frames) - 2)
    start, end = key_frames[segment], key_frames[segment + 1]
    t = (inside - start) / (end - start)
    if slopes is None:
        return values[segment] * (1.0 - t[:, None]) + values[segment + 1] * t[:, None]
    weights = hermite_basis(t)
    h = (end - start)[:, None]
    return (
        weights[:, :1] * values[segment]
        + weights[:, 1:2] * h * slopes[segment]
        + weights[:, 2:3] * values[segment + 1]
        + weights[:, 3:] * h * slopes[segment + 1]
    )


def sample_slopes(frames: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``(N, C)`` slope of ``(N, C)`` samples at each of the ``(N,)`` frames: that of the parabola through it and its
    two neighbours (one-sided at the ends)."""
    slopes = np.zeros_like(values)
    if len(frames) < 2:
        return slopes
    steps = np.diff(frames)[:, None]
    differences = np.diff(values, axis=0) / steps
    slopes[0], slopes[-1] = differences[0], differences[-1]
    before, after = steps[:-1], steps[1:]
    slopes[1:-1] = (differences[:-1] * after + differences[1:] * before) / (before + after)
    return slopes


def fit_keys(frames: np.ndarray, values: np.ndarray, tolerance: float, deviation: Deviation) -> ChannelKeys:
    """Bézier keys within ``tolerance`` of every sample (module docstring), on the first and last sample among others.

    Args:
        frames: ``(N,)`` increasing frames of the samples, N ≥ 1.
        values: ``(N, C)`` the samples of one channel (a quaternion, a location).
        tolerance: largest ``deviation`` allowed at any sample.
        deviation: ``rotation_deviation`` or ``location_deviation``.
    """
    frames = np.asarray(frames, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    prior = sample_slopes(frames, values)
    limit = tolerance * _CHECK_MARGIN
    keys, key_values, key_slopes = [0], [values[0]], [prior[0]]
    start, free_start = 0, True
    while start < len(frames) - 1:
        best = _exact_segment(values, prior, start, key_values[-1], key_slopes[-1], free_start)
        good, step, bad = start + 1, 1, None
        while bad is None and good < len(frames) - 1:
            candidate = min(start + 2 * step, len(frames) - 1)
            fitted = _fit_segment(frames, values, prior, start, candidate, key_values[-1], key_slopes[-1], free_start)
            if _within(frames, values, start, candidate, fitted, limit, deviation):
                good, best, step = candidate, fitted, 2 * step
            else:
                bad = candidate
        while bad is not None and bad - good > 1:
            middle = (good + bad) // 2
            fitted = _fit_segment(frames, values, prior, start, middle, key_values[-1], key_slopes[-1], free_start)
            if _within(frames, values, start, middle, fitted, limit, deviation):
                good, best = middle, fitted
            else:
                bad = middle
        start_value, start_slope, end_value, end_slope = best
        key_values[-1], key_slopes[-1] = start_value, start_slope
        keys.append(good)
        key_values.append(end_value)
        key_slopes.append(end_slope)
        start, free_start = good, False
    return ChannelKeys(np.array(keys), np.array(key_values), np.array(key_slopes))


_Segment = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(start value, start slope, end value, end slope)``, each ``(C,)``."""


def _exact_segment(
    values: np.ndarray, prior: np.ndarray, start: int, value: np.ndarray, slope: np.ndarray, free_start: bool
) -> _Segment:
    """The segment to the next sample that meets it exactly (with the sampled slope): always within any tolerance."""
    if free_start:
        value, slope = values[start], prior[start]
    return value, slope, values[start + 1], prior[start + 1]


def _fit_segment(
    frames: np.ndarray,
    values: np.ndarray,
    prior: np.ndarray,
    start: int,
    end: int,
    value: np.ndarray,
    slope: np.ndarray,
    free_start: bool,
) -> _Segment:
    """Least squares of the samples ``start`` (when ``free_start``) or ``start + 1`` … ``end`` over the unknown key
    values and slopes, the slopes drawn towards ``prior`` with weight ``SLOPE_PRIOR``."""
    first = start if free_start else start + 1
    span = frames[end] - frames[start]
    weights = hermite_basis((frames[first : end + 1] - frames[start]) / span)
    samples = values[first : end + 1]
    if free_start:
        design = np.stack((weights[:, 0], span * weights[:, 1], weights[:, 2], span * weights[:, 3]), axis=-1)
        target = samples
        slope_rows = (1, 3)
        prior_slopes = (prior[start], prior[end])
    else:
        design = np.stack((weights[:, 2], span * weights[:, 3]), axis=-1)
        target = samples - weights[:, :1] * value - span * weights[:, 1:2] * slope
        slope_rows = (1,)
        prior_slopes = (prior[end],)
    # A slope's prior is a row ``√w · span · (s − ŝ)``: a sample's worth of its effect across the segment.
    ridge = np.zeros((len(slope_rows), design.shape[1]))
    ridge[np.arange(len(slope_rows)), slope_rows] = math.sqrt(SLOPE_PRIOR) * span
    rows = np.concatenate((design, ridge))
    targets = np.concatenate((target, math.sqrt(SLOPE_PRIOR) * span * np.array(prior_slopes)))
    solution = np.linalg.lstsq(rows, targets, rcond=None)[0]
    if free_start:
        return solution[0], solution[1], solution[2], solution[3]
    return value, slope, solution[0], solution[1]


def _within(
    frames: np.ndarray,
    values: np.ndarray,
    start: int,
    end: int,
    segment: _Segment,
    limit: float,
    deviation: Deviation,
) -> bool:
    """Whether the segment, as float32 keys, stays within ``limit`` of the samples ``start`` … ``end``."""
    start_value, start_slope, end_value, end_slope = (np.float32(part).astype(np.float64) for part in segment)
    key_values, key_slopes = np.stack((start_value, end_value)), np.stack((start_slope, end_slope))
    curve = evaluate_curves(frames[[start, end]], key_values, key_slopes, frames[start : end + 1])
    return bool(np.all(deviation(values[start : end + 1], curve) <= limit))
