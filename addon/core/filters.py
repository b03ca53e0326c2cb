"""Temporal smoothing: the One Euro filter (Casiez, Roussel and Vogel, "1€ Filter: A Simple Speed-based Low-pass
Filter for Noisy Input in Interactive Systems", CHI 2012) on plain arrays, and a hand's bone rotations smoothed by a
smoothing spline (``smooth_bone_rotations``).

The published recurrence, per scalar channel, for samples ``x_i`` at times ``t_i``::

    x̂_1 = x_1,  dx̂_1 = 0
    T_e = t_i − t_{i−1}
    α(f_c) = 1 / (1 + τ / T_e),  τ = 1 / (2π f_c)
    dx̂_i = α(d_cutoff) · (x_i − x̂_{i−1}) / T_e + (1 − α(d_cutoff)) · dx̂_{i−1}
    f_c  = min_cutoff + beta · |dx̂_i|
    x̂_i = α(f_c) · x_i + (1 − α(f_c)) · x̂_{i−1}

Slow motion is smoothed hard (cut-off near ``min_cutoff``), fast motion passes with little lag (the cut-off
rises with the filtered speed). Arrays are ``(T, ...)`` with time first; every trailing element is its own
channel, filtered in one vectorised pass over time.

The filter is causal: made for live input, it lags behind the motion it smooths. A capture has the whole sequence,
so ``one_euro_zero_phase`` runs it forward, then backward over the result (as ``filtfilt`` does a linear filter):
the backward pass's lead cancels the forward pass's lag, and the jitter is filtered twice.

The rotations, which a rig keys and an animator edits, are smoothed by ``smoothing_spline`` instead: on held-out
rendered sequences it came closer to the truth than the zero-phase One Euro filter, and its curves, smooth where
One Euro's keep a low-frequency wobble, need fewer keys (``ROTATION_CUTOFF``). A frame without a hand weighs
almost nothing there, so that its pose is bridged from the frames around it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from . import kinematics, rotations, smoothing_spline
from .frame_blocks import frame_blocks


@dataclass(frozen=True)
class OneEuroSettings:
    """One Euro parameters of one signal.

    Attributes:
        min_cutoff: cut-off frequency at rest, Hz.
        beta: cut-off increase per unit of speed, Hz per (signal unit / s).
        d_cutoff: cut-off of the speed estimate, Hz (1 Hz, as the paper recommends).
    """

    min_cutoff: float = 1.0
    beta: float = 0.5
    d_cutoff: float = 1.0


DEFAULT_SMOOTH = 0.5
"""The ``--smooth`` strength used when none is given: the defaults below, unscaled."""

JOINT_FILTER = OneEuroSettings(min_cutoff=1.5, beta=0.5)
"""DetNet's xyz (units of the wrist → middle-MCP bone, ≈ 9 cm): a finger flick moves several units per second,
which lifts the cut-off by a few Hz."""

ROTATION_CUTOFF = 2.0
"""Hz: the smoothing spline's cut-off on the bones' parent-relative quaternions (``smooth_bone_rotations``).
Chosen on 8 held-out rendered sequences and the bundled sample (README, "Smoothing"): 1.75 Hz was closer to the
truth on the sample but farther on the sequences, 2.25 Hz the other way round; both sets came closer at 2 Hz than
with the zero-phase One Euro filter, and the sample's reduced keys fell from 25 % to 16 %."""

PIXEL_FILTER = OneEuroSettings(min_cutoff=1.5, beta=0.01)
"""Joint pixels: a hand crossing a 1280-pixel frame in 2 s moves ≈ 600 px/s, +6 Hz."""

POSITION_FILTER = OneEuroSettings(min_cutoff=1.0, beta=5.0)
"""Camera-space wrist position, metres (its depth from a single view is the noisiest signal)."""


def for_strength(settings: OneEuroSettings, strength: float) -> OneEuroSettings | None:
    """Scale a signal's settings by a smoothing strength in ``[0, 1]`` (``None``: no filtering).

    ``strength = DEFAULT_SMOOTH`` (0.5) gives ``settings`` unchanged; each 0.5 step divides (stronger) or
    multiplies (weaker) ``min_cutoff`` and ``beta`` by 10, so 1.0 smooths ten times harder and 0.0 turns the
    filter off. ``d_cutoff`` stays.
    """
    factor = _strength_factor(strength)
    if factor is None:
        return None
    return replace(settings, min_cutoff=settings.min_cutoff * factor, beta=settings.beta * factor)


def cutoff_for_strength(cutoff: float, strength: float) -> float | None:
    """A cut-off frequency, Hz, scaled by a smoothing strength in ``[0, 1]`` as ``for_strength`` scales
    ``min_cutoff`` (``None``: no smoothing)."""
    factor = _strength_factor(strength)
    return None if factor is None else cutoff * factor


def _strength_factor(strength: float) -> float | None:
    """The factor on cut-offs for a smoothing strength in ``[0, 1]`` (``for_strength``), ``None`` at 0."""
    if not 0.0 <= strength <= 1.0:
        raise ValueError(f"smoothing strength must be in [0, 1], got {strength}")
    if strength == 0.0:
        return None
    return 100.0 ** (DEFAULT_SMOOTH - strength)


def _alpha(cutoff: np.ndarray | float, period: float) -> np.ndarray | float:
    tau = 1.0 / (2.0 * math.pi * cutoff)
    return 1.0 / (1.0 + tau / period)


def one_euro(
    values: np.ndarray, times: np.ndarray, settings: OneEuroSettings, out: np.ndarray | None = None
) -> np.ndarray:
    """The One Euro filter (module docstring) along axis 0.

    Args:
        values: ``(T, ...)`` samples; every trailing element is a channel.
        times: ``(T,)`` strictly increasing sample times, seconds (e.g. ``frame_index / fps``).
        settings: the filter's parameters.
        out: a float64 array of ``values``' shape for the result (``values`` itself filters in place: each sample
            is read before its result is written); ``None``: a new one.

    Returns:
        ``(T, ...)`` float64 filtered samples (``out`` when given); the first equals the input.
    """
    values = np.asarray(values, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    if out is not None and (out.dtype != np.float64 or out.shape != values.shape):
        raise TypeError(f"out must be float64 of shape {values.shape}, got {out.dtype} of shape {out.shape}")
    if times.shape != values.shape[:1]:
        raise ValueError(f"times has shape {times.shape}, expected ({len(values)},)")
    periods = np.diff(times)
    if np.any(periods <= 0.0):
        raise ValueError("sample times must increase strictly")
    filtered = np.empty_like(values) if out is None else out
    if len(values) == 0:
        return filtered
    filtered[0] = values[0]
    speed = np.zeros_like(values[0])
    for i, period in enumerate(periods, start=1):
        speed_alpha = _alpha(settings.d_cutoff, float(period))
        speed = speed_alpha * (values[i] - filtered[i - 1]) / period + (1.0 - speed_alpha) * speed
        alpha = _alpha(settings.min_cutoff + settings.beta * np.abs(speed), float(period))
        filtered[i] = alpha * values[i] + (1.0 - alpha) * filtered[i - 1]
    return filtered


def one_euro_zero_phase(
    values: np.ndarray, times: np.ndarray, settings: OneEuroSettings, out: np.ndarray | None = None
) -> np.ndarray:
    """``one_euro`` forward in time, then backward over its output (module docstring): ``(T, ...)`` float64, in
    ``out`` when given (``values`` itself filters in place), the backward pass over the forward one in place."""
    forward = one_euro(values, times, settings, out)
    times = np.asarray(times, dtype=np.float64)
    if len(times):
        one_euro(forward[::-1], times[-1] - times[::-1], settings, out=forward[::-1])
    return forward


def smooth_bone_rotations(quat_global: np.ndarray, times: np.ndarray, found: np.ndarray, cutoff: float) -> np.ndarray:
    """A hand's bone rotations smoothed by the smoothing spline, each bone relative to its parent, in place.

    A bone's pose in a rig is its rotation relative to its parent (``bone_space.parent_local``), and that is what
    an animator's curves hold: filtered as global rotations, each bone on its own, a finger's relative rotation
    would keep the difference of two filters' residual jitter. The parent-relative quaternions are put in one
    hemisphere over time (``rotations.make_continuous``, so that ``q`` is never averaged with ``−q``), their
    components smoothed as channels (``smoothing_spline.smooth``) and renormalised.

    Frames without a hand are bridged, as the keys bridge them (``key_plan``): between frames with a hand they
    weigh nothing, so that the spline runs through them from its neighbours; before the first frame with a hand
    and after the last they hold its pose. With fewer than two frames with a hand every frame weighs the same.

    Args:
        quat_global: ``(T, 21, 4)`` float64 unit (w, x, y, z) global rotations in DESIGN.md's joint order;
            overwritten with the result, which is returned (continuous in time, unit).
        times: ``(T,)`` strictly increasing sample times, seconds.
        found: ``(T,)`` bool, the frames with a hand (``TrackerSettings.found_hand``).
        cutoff: the spline's cut-off, Hz (``ROTATION_CUTOFF`` at the default strength).
    """
    seen = np.flatnonzero(found)
    bridged = len(seen) >= 2
    weights = np.asarray(found, dtype=np.float64) if bridged else np.ones(len(quat_global))
    if bridged:
        # Weighing nothing, a frame without a hand could still carry a wrong hemisphere across its gap: it takes the
        # pose of the last frame with a hand before it (the first frame's, before that), so the signs run on.
        lost = np.flatnonzero(~np.asarray(found, dtype=bool))
        quat_global[lost] = quat_global[seen[np.maximum(np.searchsorted(seen, lost) - 1, 0)]]
    for block in frame_blocks(len(quat_global)):  # temporaries a block's size, not the sequence's
        quat_global[block] = kinematics.global_to_local(quat_global[block])
    rotations.make_continuous(quat_global, axis=0, in_place=True)
    smoothing_spline.smooth(quat_global, times, weights, cutoff, out=quat_global)
    rotations.normalize(quat_global, in_place=True)
    for block in frame_blocks(len(quat_global)):
        quat_global[block] = kinematics.local_to_global(quat_global[block])
    if bridged:
        quat_global[: seen[0]] = quat_global[seen[0]]
        quat_global[seen[-1] + 1 :] = quat_global[seen[-1]]
    return rotations.make_continuous(quat_global, axis=0, in_place=True)
