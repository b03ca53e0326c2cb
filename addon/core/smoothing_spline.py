"""A smoothing spline over a whole sequence: Whittaker–Henderson smoothing with a second-derivative penalty (no bpy).

For samples ``y_i`` at times ``t_i`` with weights ``w_i``, the smoothed ``z`` minimises::

    Σ_i w_i (y_i − z_i)²  +  Λ Σ_i (h̄_i / h) (z''_i)²

where ``z''_i`` is the second divided difference at an inner sample (``2 ((z_{i+1} − z_i) / h_i − (z_i − z_{i−1})
/ h_{i−1}) / (h_{i−1} + h_i)``, ``h_i = t_{i+1} − t_i``), ``h̄_i`` the mean of its two steps and ``h`` the mean step.
At a steady rate this is a linear filter with the gain ``1 / (1 + Λ (2 sin(π f h) / h)⁴)`` at frequency ``f``:
``Λ = (2π f_c)⁻⁴`` passes slow motion, halves the frequency ``f_c`` and removes faster jitter, with no lag and little
overshoot at a turn. A weight near zero leaves a sample to be bridged by its neighbours (the spline runs smoothly
through a gap), which is how a frame without a hand gets the pose of the frames around it.

The normal equations ``(W + Λ DᵀSD) z = W y`` are pentadiagonal; ``smooth`` solves them in ``O(T)`` by an
``LDLᵀ`` factorisation, once for all channels, a window of ``WINDOW_SAMPLES`` at a time: the spline's answer to a
sample dies away as ``exp(−π√2 f_c |t|)`` over samples with weight (its poles, ``Λ s⁴ = −1``), so each window is
solved with margins of ``SETTLED_DECAY`` such lengths of weighted time on either side and equals one solve of the
whole sequence within that solve's own rounding (1e-9 of the signal's size where a stiff spline spans long gaps),
while a long sequence (on disk, ``disk_arrays``) stays resident a window at a time.
"""

from __future__ import annotations

import math

import numpy as np

from .disk_arrays import disk_array, release
from .frame_blocks import frame_blocks

WINDOW_SAMPLES = 2048
"""Samples solved at once besides the margins (module docstring): a minute of 30 fps footage."""

SETTLED_DECAY = 36.0
"""Decay lengths in a window's margins: a sample beyond them would move the window's answer by ``e⁻³⁶`` (2e-16) of
its size, less than the solve's rounding."""


def stiffness(cutoff: float) -> float:
    """``Λ`` (s⁴) of the module docstring for a cut-off ``cutoff`` Hz (> 0): the frequency whose gain is 1/2."""
    if not (math.isfinite(cutoff) and cutoff > 0.0):
        raise ValueError(f"cut-off is {cutoff}; expected a frequency above 0 Hz")
    return (2.0 * math.pi * cutoff) ** -4


def smooth(
    values: np.ndarray, times: np.ndarray, weights: np.ndarray, cutoff: float, out: np.ndarray | None = None
) -> np.ndarray:
    """The smoothing spline (module docstring) of ``values`` along axis 0.

    Args:
        values: ``(T, ...)`` samples; every trailing element is a channel, all smoothed with the same weights.
        times: ``(T,)`` strictly increasing sample times, seconds.
        weights: ``(T,)`` each sample's weight, ≥ 0; every sample weighs 1 in the filter the cut-off describes.
            Three samples or more need two of them above 0.
        cutoff: the frequency halved, Hz (``stiffness``).
        out: a C-contiguous float64 array of ``values``' shape for the result (``values`` itself is smoothed in
            place); ``None``: a new one.

    Returns:
        ``(T, ...)`` float64 smoothed samples (``out`` when given); fewer than three samples are returned as given.
    """
    values = np.asarray(values, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    if out is not None and (out.dtype != np.float64 or out.shape != values.shape or not out.flags.c_contiguous):
        raise TypeError(f"out must be C-contiguous float64 of shape {values.shape}, got {out.dtype} {out.shape}")
    if times.shape != values.shape[:1] or weights.shape != values.shape[:1]:
        raise ValueError(f"times {times.shape} and weights {weights.shape} must be ({len(values)},)")
    steps = np.diff(times)
    if np.any(steps <= 0.0):
        raise ValueError("sample times must increase strictly")
    if np.any(weights < 0.0) or not np.all(np.isfinite(weights)):
        raise ValueError("weights must be finite and at least 0")
    result = np.empty(values.shape) if out is None else out  # C-contiguous: its reshape below is a view
    if len(values) < 3:
        result[...] = values
        return result
    if np.count_nonzero(weights) < 2:
        raise ValueError("a smoothing spline needs two samples with a weight above 0")
    source = values
    if len(values) > WINDOW_SAMPLES and np.shares_memory(values, result):  # windows read samples others overwrite
        source = disk_array(values.shape)
        for part in frame_blocks(len(values), values, source):
            source[part] = values[part]
    samples, columns = source.reshape(len(values), -1), result.reshape(len(values), -1)  # views: C-contiguous
    stiffness_s4, mean_step = stiffness(cutoff), float(np.mean(steps))
    for lo, start, end, hi in _windows(steps, weights, cutoff):
        rhs = samples[lo:hi] * weights[lo:hi, None]
        _solve_pentadiagonal(*_normal_bands(steps[lo : hi - 1], weights[lo:hi], stiffness_s4, mean_step), rhs)
        columns[start:end] = rhs[start - lo : end - lo]
        release(source, result)
    return result


def _windows(steps: np.ndarray, weights: np.ndarray, cutoff: float) -> list[tuple[int, int, int, int]]:
    """``(lo, start, end, hi)`` of each window: samples ``start:end`` are solved from ``lo:hi``, whose margins hold
    ``SETTLED_DECAY`` decay lengths of weighted time (a weight's fourth root, up to 1, times each step after a sample),
    or reach the sequence's ends; at least two samples each side, and two with a weight above 0 in all."""
    count = len(weights)
    margin = SETTLED_DECAY / (math.pi * math.sqrt(2.0) * cutoff)
    reach = np.concatenate(([0.0], np.cumsum(steps * np.minimum(weights[:-1], 1.0) ** 0.25)))
    weighted = np.concatenate(([0], np.cumsum(weights > 0.0)))
    windows = []
    for start in range(0, count, WINDOW_SAMPLES):
        end = min(start + WINDOW_SAMPLES, count)
        lo = int(np.searchsorted(reach, reach[start] - margin, side="right")) - 1
        hi = int(np.searchsorted(reach, reach[end - 1] + margin, side="left")) + 1
        lo, hi = max(min(lo, start - 2), 0), min(max(hi, end + 2), count)
        if weighted[hi] - weighted[lo] < 2:
            lo, hi = 0, count
        windows.append((lo, start, end, hi))
    return windows


def _normal_bands(
    steps: np.ndarray, weights: np.ndarray, stiffness_s4: float, mean_step: float
) -> tuple[np.ndarray, ...]:
    """The diagonal ``(T,)`` and the first ``(T−1,)`` and second ``(T−2,)`` super-diagonals of ``W + Λ DᵀSD`` over
    samples ``weights`` ``(T,)`` ``steps`` ``(T−1,)`` apart, ``h`` being the whole sequence's ``mean_step``."""
    before, after = steps[:-1], steps[1:]
    span = before + after
    # Row i of D: the second divided difference at sample i + 1, over samples i, i + 1, i + 2.
    first, last = 2.0 / (before * span), 2.0 / (after * span)
    middle = -(first + last)
    scale = stiffness_s4 * (0.5 * span) / mean_step
    diagonal = weights.copy()
    diagonal[:-2] += scale * first * first
    diagonal[1:-1] += scale * middle * middle
    diagonal[2:] += scale * last * last
    upper = np.zeros(len(weights) - 1)
    upper[:-1] += scale * first * middle
    upper[1:] += scale * middle * last
    return diagonal, upper, scale * first * last


def _solve_pentadiagonal(diagonal: np.ndarray, upper: np.ndarray, upper2: np.ndarray, rhs: np.ndarray) -> None:
    """Solve the symmetric positive definite pentadiagonal system for ``(T, C)`` ``rhs``, in place (``LDLᵀ``)."""
    count = len(diagonal)
    pivot, sub, sub2 = np.empty(count), np.zeros(count), np.zeros(count)
    for i in range(count):
        if i >= 2:
            sub2[i] = upper2[i - 2] / pivot[i - 2]
        if i >= 1:
            sub[i] = (upper[i - 1] - (sub2[i] * sub[i - 1] * pivot[i - 2] if i >= 2 else 0.0)) / pivot[i - 1]
        pivot[i] = diagonal[i] - sub[i] ** 2 * (pivot[i - 1] if i >= 1 else 0.0)
        pivot[i] -= sub2[i] ** 2 * pivot[i - 2] if i >= 2 else 0.0
    rhs[1] -= sub[1] * rhs[0]
    for i in range(2, count):
        rhs[i] -= sub[i] * rhs[i - 1] + sub2[i] * rhs[i - 2]
    rhs /= pivot[:, None]
    rhs[count - 2] -= sub[count - 1] * rhs[count - 1]
    for i in range(count - 3, -1, -1):
        rhs[i] -= sub[i + 1] * rhs[i + 1] + sub2[i + 2] * rhs[i + 2]
