"""Temporal smoothing of a capture: the smoothing spline (``smoothing_spline``) on every signal, over the whole take.

A capture has the whole sequence, so nothing need be causal: the spline smooths each signal with no lag and little
overshoot at a turn, passing slow motion and halving its cut-off frequency. Frames without a hand (``found`` false,
the tracker's ``found_hand``) weigh nothing: between frames with a hand the spline runs through them from its
neighbours, and before the first frame with a hand and after the last they hold its values, as the keys do
(``key_plan``). With a single frame with a hand every frame holds it; with none, every frame weighs the same.

Every cut-off was chosen on 8 held-out rendered sequences and the bundled sample, against the zero-phase One Euro
filters the spline replaced, which were farther from the truth on both (README, "Smoothing"). ``--smooth`` scales
them all (``cutoff_for_strength``).
"""

from __future__ import annotations

import numpy as np

from . import kinematics, rotations, smoothing_spline
from .disk_arrays import release
from .frame_blocks import frame_blocks

DEFAULT_SMOOTH = 0.5
"""The ``--smooth`` strength used when none is given: the cut-offs below, unscaled."""

PIXEL_CUTOFF = 2.5
"""Hz, on the joints' pixels (``joints_uv``): 4 Hz read the sequences (10.84 px against 12.66) and the one-hand
sample (5.92 against 6.02) better, and the two-hand sample's right hand worse (7.28 px against 7.14), which DetNet
reads with a bias on some poses."""

JOINT_CUTOFF = 4.0
"""Hz, on DetNet's root-relative joints (``joints_xyz``)."""

ROTATION_CUTOFF = 2.0
"""Hz, on the bones' parent-relative quaternions (``smooth_bone_rotations``): 1.75 Hz came closer to the truth on
the sample but farther on the sequences, 2.25 Hz the other way round."""

RAY_CUTOFF = 4.0
"""Hz, on the direction of the wrist from the camera (``smooth_wrist_position``): where it is in the image."""

DEPTH_CUTOFF = 1.0
"""Hz, on the wrist's distance from the camera, which a single view reads worst (``smooth_wrist_position``)."""

MIN_DEPTH = 0.01
"""Metres: a wrist placed nearer the camera than this (a frame read wrongly) is bridged like a frame without a
hand (``smooth_wrist_position``)."""


def cutoff_for_strength(cutoff: float, strength: float) -> float | None:
    """A cut-off, Hz, for a smoothing strength in ``[0, 1]`` (``None``: no smoothing).

    ``strength = DEFAULT_SMOOTH`` (0.5) gives ``cutoff`` unchanged; each 0.5 step divides (stronger) or multiplies
    (weaker) it by 10, so 1.0 smooths ten times lower and 0.0 turns the smoothing off.
    """
    if not 0.0 <= strength <= 1.0:
        raise ValueError(f"smoothing strength must be in [0, 1], got {strength}")
    if strength == 0.0:
        return None
    return cutoff * 100.0 ** (DEFAULT_SMOOTH - strength)


def smooth_track(values: np.ndarray, times: np.ndarray, found: np.ndarray, cutoff: float) -> np.ndarray:
    """``(T, ...)`` float64 C-contiguous samples (pixels, joints) smoothed in place, frames not ``found`` bridged
    (module docstring); returned.

    Args:
        values: ``(T, ...)`` samples; every trailing element is a channel.
        times: ``(T,)`` strictly increasing sample times, seconds.
        found: ``(T,)`` bool, the frames with a hand.
        cutoff: the spline's cut-off, Hz.
    """
    weights, seen = _bridging(found, len(values))
    if len(seen) > 1:
        smoothing_spline.smooth(values, times, weights, cutoff, out=values)
    return _hold_ends(values, seen)


def smooth_wrist_position(
    root_cam: np.ndarray, times: np.ndarray, found: np.ndarray, ray_cutoff: float, depth_cutoff: float
) -> np.ndarray:
    """``(T, 3)`` float64 wrist positions (metres, OpenCV camera axes: z forward) smoothed in place, frames not
    ``found`` bridged (module docstring); returned.

    The wrist's direction from the camera (``x / z``, ``y / z``: where it is in the image, read as well as the
    joints' pixels) and its depth ``z`` (read from the hand's size in the image, far noisier) are smoothed apart, at
    ``ray_cutoff`` and ``depth_cutoff`` Hz, so that the depth's jitter is taken out without slowing the wrist's
    motion across the image. A frame whose wrist is placed nearer than ``MIN_DEPTH`` (behind the camera, at its lens:
    read wrongly) is bridged too.
    """
    placed = np.asarray(found, dtype=bool) & (root_cam[:, 2] >= MIN_DEPTH)
    weights, seen = _bridging(placed, len(root_cam))
    if len(seen) == 1:
        return _hold_ends(root_cam, seen)
    depth = np.maximum(root_cam[:, 2], MIN_DEPTH)
    ray = root_cam[:, :2] / depth[:, None]
    smoothing_spline.smooth(ray, times, weights, ray_cutoff, out=ray)
    smoothing_spline.smooth(depth, times, weights, depth_cutoff, out=depth)
    np.multiply(ray, depth[:, None], out=root_cam[:, :2])
    root_cam[:, 2] = depth
    return _hold_ends(root_cam, seen)


def smooth_bone_rotations(quat_global: np.ndarray, times: np.ndarray, found: np.ndarray, cutoff: float) -> np.ndarray:
    """A hand's bone rotations smoothed by the smoothing spline, each bone relative to its parent, in place.

    A bone's pose in a rig is its rotation relative to its parent (``bone_space.parent_local``), and that is what
    an animator's curves hold: smoothed as global rotations, each bone on its own, a finger's relative rotation
    would keep some of its parent's jitter. The parent-relative quaternions are put in one hemisphere over time
    (``rotations.make_continuous``, so that ``q`` is never averaged with ``−q``), their components smoothed as
    channels and renormalised; frames not ``found`` are bridged (module docstring).

    Args:
        quat_global: ``(T, 21, 4)`` float64 unit (w, x, y, z) global rotations in DESIGN.md's joint order;
            overwritten with the result, which is returned (continuous in time, unit).
        times: ``(T,)`` strictly increasing sample times, seconds.
        found: ``(T,)`` bool, the frames with a hand.
        cutoff: the spline's cut-off, Hz (``ROTATION_CUTOFF`` at the default strength).
    """
    weights, seen = _bridging(found, len(quat_global))
    if len(seen) == 1:
        return _hold_ends(quat_global, seen)
    # Weighing nothing, a frame without a hand could still carry a wrong hemisphere across its gap: it takes the pose
    # of the last frame with a hand before it (the first frame's, before that), so the signs run on.
    lost = np.flatnonzero(weights == 0.0)
    held = seen[np.maximum(np.searchsorted(seen, lost) - 1, 0)]
    for block in frame_blocks(len(quat_global), quat_global):  # resident pages a block of frames at a time
        inside = slice(*np.searchsorted(lost, (block.start, block.stop)))
        quat_global[lost[inside]] = quat_global[held[inside]]
    for block in frame_blocks(len(quat_global), quat_global):
        quat_global[block] = kinematics.global_to_local(quat_global[block])
    rotations.make_sequence_continuous(quat_global)
    smoothing_spline.smooth(quat_global, times, weights, cutoff, out=quat_global)
    for block in frame_blocks(len(quat_global), quat_global):
        quat_global[block] = kinematics.local_to_global(rotations.normalize(quat_global[block], in_place=True))
    _hold_ends(quat_global, seen)
    return rotations.make_sequence_continuous(quat_global)


def _bridging(found: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """``(T,)`` spline weights (1 where ``found``, else 0) and the ``(K,)`` frames found, for ``count`` frames; with
    none found, every frame's weight is 1 and every frame counts as found (nothing to bridge from)."""
    found = np.asarray(found)
    if found.dtype != bool or found.shape != (count,):
        raise ValueError(f"found must be ({count},) bool, got {found.dtype} of shape {found.shape}")
    seen = np.flatnonzero(found)
    if len(seen) == 0:
        return np.ones(count), np.arange(count)
    return found.astype(np.float64), seen


def _hold_ends(values: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """``values`` with the frames before the first of ``seen`` and after the last set to theirs, in place (its pages
    released after: ``disk_arrays``)."""
    if len(seen) == 0:
        return values
    values[: seen[0]] = values[seen[0]]
    values[seen[-1] + 1 :] = values[seen[-1]]
    release(values)
    return values
