"""Which samples of a capture become keys: every frame with a hand, or as few Bézier keys as keep the curves within
a tolerance (``key_reduction``); frames where the hand was lost are bridged, not keyed (no bpy).

Frames where DetNet hardly saw the joints (``lost_frames``: mean joint confidence below ``LOST_CONFIDENCE``, the
tracker's no-hand threshold) get no keys at all, reduced or not: the curves bridge them from the keys on either side
(a stretch at the start or the end holds the nearest key's value, Blender's constant extrapolation), and
``KeyPlan.lost`` lists the stretches, for the writer to mark. A capture in which no frame has a hand is keyed as it is.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import numpy as np

from .key_reduction import ChannelKeys, Deviation, fit_keys, location_deviation, rotation_deviation

LOST_CONFIDENCE = 0.3
"""A frame whose mean joint confidence is below this has no hand (``inference.tracker.TrackerSettings``'s
``min_confidence``, which the capture's lost-hand warning uses too)."""
DEFAULT_ROTATION_TOLERANCE = math.radians(0.5)
DEFAULT_LOCATION_TOLERANCE = 0.001


@dataclass(frozen=True)
class KeySettings:
    """How a capture's keys are written.

    Attributes:
        reduce: Bézier keys, only those needed within the tolerances (else a linear key on every frame).
        rotation_tolerance: largest angle between a bone's sampled and keyed rotation, radians.
        location_tolerance: largest distance between the sampled and keyed location, metres.
        bridge_lost: leave frames with no hand (``lost_frames``) unkeyed, bridged by their neighbours.
    """

    reduce: bool = False
    rotation_tolerance: float = DEFAULT_ROTATION_TOLERANCE
    location_tolerance: float = DEFAULT_LOCATION_TOLERANCE
    bridge_lost: bool = True

    def __post_init__(self) -> None:
        for name in ("rotation_tolerance", "location_tolerance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} is {value}; expected a tolerance above 0")


def add_key_arguments(parser: argparse.ArgumentParser) -> None:
    """``--reduce-keys``, ``--rotation-tolerance DEGREES`` and ``--location-tolerance MM`` for Blender output."""
    parser.add_argument(
        "--reduce-keys",
        action="store_true",
        help="Blender output: Bézier keys, only those needed within the tolerances (default: a key on every frame)",
    )
    parser.add_argument(
        "--rotation-tolerance",
        type=_positive,
        default=math.degrees(DEFAULT_ROTATION_TOLERANCE),
        metavar="DEGREES",
        help="with --reduce-keys: largest turn of a bone off the capture (default %(default)g)",
    )
    parser.add_argument(
        "--location-tolerance",
        type=_positive,
        default=1000.0 * DEFAULT_LOCATION_TOLERANCE,
        metavar="MM",
        help="with --reduce-keys and --root-motion: largest wrist offset from the capture (default %(default)g)",
    )


def key_settings(args: argparse.Namespace) -> KeySettings:
    """The ``KeySettings`` of ``add_key_arguments``'s options."""
    return KeySettings(
        reduce=args.reduce_keys,
        rotation_tolerance=math.radians(args.rotation_tolerance),
        location_tolerance=args.location_tolerance / 1000.0,
    )


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"expected a tolerance above 0, got {text}")
    return value


@dataclass(frozen=True)
class KeyPlan:
    """The keys of a capture's curves, and how far they come from the samples.

    Attributes:
        rotations: per bone (``ARTICULATED_JOINTS`` order), the keys of its four quaternion curves.
        location: the keys of the three location curves, or ``None`` without locations.
        lost: the stretches of samples left unkeyed (no hand found), ``(first, last)`` inclusive, in order.
        rotation_deviation: largest angle between a sampled rotation and its curves there, radians, over the
            samples with a hand.
        location_deviation: the same for the location, metres (0 without locations).
        keys: keys on all curves together.
        samples: keys one per sample on every curve would be.
    """

    rotations: list[ChannelKeys]
    location: ChannelKeys | None
    lost: list[tuple[int, int]]
    rotation_deviation: float
    location_deviation: float
    keys: int
    samples: int

    @property
    def reduced(self) -> bool:
        """Whether the keys are reduced Bézier keys (else a linear key on every frame with a hand)."""
        return bool(self.rotations) and self.rotations[0].slopes is not None

    def summary(self) -> str:
        """One line for a report: keys kept and, reduced, the largest deviations; the bridged stretches."""
        if self.reduced:
            share = 100.0 * self.keys / max(self.samples, 1)
            line = f"{self.keys} of {self.samples} keys ({share:.0f}%), the largest deviation "
            line += f"{math.degrees(self.rotation_deviation):.2f}°"
            if self.location is not None:
                line += f" and {1000.0 * self.location_deviation:.2f} mm"
        else:
            line = f"a key on each of {len(self.rotations[0].samples) if self.rotations else 0} frames"
        if self.lost:
            frames = sum(last - first + 1 for first, last in self.lost)
            line += f"; {frames} frames without a hand, in {len(self.lost)} stretches, bridged"
        return line


def lost_frames(confidence: np.ndarray, threshold: float = LOST_CONFIDENCE) -> np.ndarray:
    """``(T,)`` bool: frames whose ``(T, 21)`` joint confidence averages below ``threshold`` (no hand found)."""
    return np.mean(np.asarray(confidence, dtype=np.float64), axis=-1) < threshold


def stretches(mask: np.ndarray) -> list[tuple[int, int]]:
    """The runs of ``True`` in a ``(T,)`` bool mask as ``(first, last)`` indices, inclusive, in order."""
    padded = np.concatenate(([False], np.asarray(mask, dtype=bool), [False]))
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return [(int(first), int(end) - 1) for first, end in zip(edges[0::2], edges[1::2], strict=True)]


def plan_keys(
    frames: np.ndarray,
    quaternions: np.ndarray,
    locations: np.ndarray | None,
    confidence: np.ndarray,
    settings: KeySettings,
) -> KeyPlan:
    """The keys of a capture's curves under ``settings`` (module docstring).

    Args:
        frames: ``(T,)`` increasing frames of the samples, T ≥ 1.
        quaternions: ``(T, B, 4)`` each bone's pose quaternion, continuous in time.
        locations: ``(T, 3)`` the root bone's pose location, metres, or ``None``.
        confidence: ``(T, 21)`` DetNet's joint confidence.
        settings: reduction, tolerances and bridging.
    """
    frames = np.asarray(frames, dtype=np.float64)
    lost = lost_frames(confidence) if settings.bridge_lost else np.zeros(len(frames), dtype=bool)
    if lost.all():
        lost[:] = False
    seen = np.flatnonzero(~lost)

    def channel(values: np.ndarray, tolerance: float, deviation: Deviation) -> tuple[ChannelKeys, float]:
        if settings.reduce:
            fitted = fit_keys(frames[seen], values[seen], tolerance, deviation)
            keys = ChannelKeys(seen[fitted.samples], fitted.values, fitted.slopes)
        else:
            keys = ChannelKeys(seen, values[seen], None)
        stored = ChannelKeys(
            keys.samples,
            keys.values.astype(np.float32).astype(np.float64),
            None if keys.slopes is None else keys.slopes.astype(np.float32).astype(np.float64),
        )
        curve = stored.evaluate(frames, frames[seen])
        return keys, float(np.max(deviation(values[seen], curve), initial=0.0))

    rotation_keys, worst_rotation = [], 0.0
    for bone in range(quaternions.shape[1]):
        keys, worst = channel(quaternions[:, bone], settings.rotation_tolerance, rotation_deviation)
        rotation_keys.append(keys)
        worst_rotation = max(worst_rotation, worst)
    location_keys, worst_location = None, 0.0
    if locations is not None:
        location_keys, worst_location = channel(locations, settings.location_tolerance, location_deviation)
    channels = [*rotation_keys, *([] if location_keys is None else [location_keys])]
    return KeyPlan(
        rotations=rotation_keys,
        location=location_keys,
        lost=stretches(lost),
        rotation_deviation=worst_rotation,
        location_deviation=worst_location,
        keys=sum(keys.values.size for keys in channels),
        samples=sum(keys.values.shape[1] for keys in channels) * len(frames),
    )
