"""The bundled two-hand sample's motion and ground truth (no bpy; ``render_sample --two-hands`` renders it).

Two open hands, palms to the camera and fingers up, each going through its own gestures while turning: the right
hand starts on the image's left, the left hand on its right (as a person facing the camera holds them). They cross
once, the right hand passing in front (nearer the camera) and hiding up to half of the left one; later the left hand,
now on the image's left, leaves the frame through its left edge and comes back. The truth is a two-hand ``Take``
projected with the pipeline's default 60° camera; ``present`` says where some of a hand is in the picture (its
confidence 1 there, 0 elsewhere).

``visible_fractions`` measures how much of each hand the camera sees on each frame (its skinned mesh rasterised,
the nearer hand in front), which a comparison with the truth uses to leave out the frames where a hand is cut by the
frame's edge or hidden behind the other.

The left hand is the x-mirror of a right hand's motion (DESIGN.md, Handedness): its rotations
``rotations.mirror_x`` of the right-hand ones and its joints and mesh mirrored, so its rig (the mirrored right one,
``blender.rig``) takes the truth as a capture's left hand.
"""

from __future__ import annotations

import cv2
import numpy as np

from addon.core import kinematics, rotations
from addon.core.capture_result import CaptureResult
from addon.core.hand_model import HandModel, default_hand_model
from addon.core.take import Take
from addon.inference.placement import camera_matrix, focal_from_fov

from .pose_sampler import GESTURES, PoseSampler, gesture_angles

SIZE = (400, 300)
FPS = 30.0
FRAMES = 105
SOURCE = "hands.mp4"
MIRROR = np.array([-1.0, 1.0, 1.0])
"""x → −x: a right hand's camera-space points → the mirrored left hand's."""

GESTURES_BY_HAND: dict[str, tuple[str, ...]] = {
    "right": ("relaxed", "point", "victory", "spread", "fist", "ok", "relaxed"),
    "left": ("spread", "fist", "thumbs_up", "relaxed", "victory", "point", "spread"),
}
WRIST_KEYS: dict[str, tuple[tuple[int, ...], tuple[tuple[float, float, float], ...]]] = {
    "right": (
        (0, 18, 48, 62, FRAMES - 1),
        ((-0.085, 0.08, 0.46), (-0.08, 0.07, 0.42), (0.09, 0.07, 0.42), (0.085, 0.08, 0.46), (0.085, 0.08, 0.46)),
    ),
    "left": (
        (0, 18, 48, 58, 69, 79, 91, FRAMES - 1),
        (
            (0.085, 0.08, 0.46),
            (0.08, 0.095, 0.50),
            (-0.09, 0.095, 0.50),
            (-0.085, 0.08, 0.46),
            (-0.45, 0.08, 0.46),
            (-0.45, 0.08, 0.46),
            (-0.085, 0.08, 0.46),
            (-0.085, 0.08, 0.46),
        ),
    ),
}
"""Each hand's wrist at key frames, camera metres (OpenCV axes), eased in between: they cross between frames 18 and
48, the right hand nearer the camera; the left hand is beyond the frame's left edge between its fifth and sixth
keys."""
TURN_PHASE = {"right": 0.0, "left": 0.35}
"""Where in its turning cycle each hand starts, in cycles."""


def _ease(frames: int, keys: tuple[int, ...], values: np.ndarray) -> np.ndarray:
    """``(frames, ...)``: ``values`` ``(K, ...)`` at the key frames, smoothstep-eased between them, held beyond."""
    time = np.arange(frames, dtype=np.float64)
    segment = np.clip(np.searchsorted(keys, time, side="right") - 1, 0, len(keys) - 2)
    start, end = np.asarray(keys)[segment], np.asarray(keys)[segment + 1]
    ease = np.clip((time - start) / (end - start), 0.0, 1.0)
    ease = ease * ease * (3.0 - 2.0 * ease)
    shape = (-1,) + (1,) * (values.ndim - 1)
    return values[segment] * (1.0 - ease.reshape(shape)) + values[segment + 1] * ease.reshape(shape)


def gesture_track(names: tuple[str, ...], frames: int) -> np.ndarray:
    """``(frames, 15, 3)`` joint angles easing from each named gesture to the next, evenly spaced."""
    keys = np.stack([gesture_angles(GESTURES[name]) for name in names])
    return _ease(frames, tuple(np.linspace(0, frames - 1, len(names)).round().astype(int)), keys)


def right_hand_turns(frames: int, phase: float) -> np.ndarray:
    """``(frames, 4)`` a right hand's global rotation: palm to the camera, fingers up, turning about both image
    axes (``render_sample.wrist_rotations``' motion, gentler, starting ``phase`` cycles in)."""
    facing = rotations.from_matrix(np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    cycle = 2.0 * np.pi * (np.linspace(0.0, 1.0, frames) + phase)
    turn = np.radians(35.0) * np.sin(cycle)[:, None] * np.array([0.0, 1.0, 0.0])
    tilt = np.radians(15.0) * np.sin(2.0 * cycle)[:, None] * np.array([1.0, 0.0, 0.0])
    swing = rotations.multiply(rotations.from_axis_angle(turn), rotations.from_axis_angle(tilt))
    return rotations.multiply(swing, facing)


def _right_hand_motion(model: HandModel, hand: str) -> tuple[np.ndarray, np.ndarray]:
    """``(T, 21, 4)`` global rotations and ``(T, 3)`` wrist positions of ``hand`` as a right hand moves: the hand
    itself for the right, its x-mirror for the left (metres, camera axes)."""
    local = PoseSampler(model).angles_to_local(gesture_track(GESTURES_BY_HAND[hand], FRAMES))
    local[:, 0] = right_hand_turns(FRAMES, TURN_PHASE[hand])
    keys, positions = WRIST_KEYS[hand]
    wrist = _ease(FRAMES, keys, np.array(positions))
    if hand == "left":
        wrist = wrist * MIRROR
    return rotations.canonical(kinematics.local_to_global(local)), wrist


def posed_hand(model: HandModel, hand: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``hand``'s truth as posed: ``(T, 21, 4)`` global rotations, ``(T, 21, 3)`` joints and ``(T, V, 3)`` mesh
    vertices, camera metres, in the true (unmirrored) camera."""
    quat, wrist = _right_hand_motion(model, hand)
    vertices, joints = model.pose(quat, root_position=wrist)
    if hand == "left":
        return rotations.mirror_x(quat), joints * MIRROR, vertices * MIRROR
    return quat, joints, vertices


def project(points: np.ndarray) -> np.ndarray:
    """``(..., 3)`` camera metres → ``(..., 2)`` pixels of the sample's camera (``focal_from_fov(SIZE)``)."""
    projected = points @ camera_matrix(SIZE, focal_from_fov(SIZE)).T
    return projected[..., :2] / projected[..., 2:]


def ground_truth(model: HandModel | None = None) -> Take:
    """The sample's motion as a two-hand ``Take`` (module docstring)."""
    model = model or default_hand_model()
    hands = []
    for hand in ("right", "left"):
        quat, joints, _ = posed_hand(model, hand)
        uv = project(joints)
        width, height = SIZE
        inside = (uv[..., 0] > -0.5) & (uv[..., 0] < width - 0.5) & (uv[..., 1] > -0.5) & (uv[..., 1] < height - 0.5)
        present = inside.any(axis=1)
        hands.append(
            CaptureResult(
                joints_uv=uv,
                joints_xyz=kinematics.normalize_joints(joints),
                quat_global=quat,
                beta=np.zeros(model.num_betas),
                confidence=np.repeat(present[:, None].astype(np.float64), joints.shape[1], axis=1),
                frame_index=np.arange(FRAMES),
                fps=FPS,
                image_size=SIZE,
                hand=hand,
                root_cam=joints[:, 0],
                source=SOURCE,
                focal=focal_from_fov(SIZE),
                present=present,
            )
        )
    return Take(tuple(hands))


def visible_fractions(model: HandModel | None = None, margin: int = 320) -> dict[str, np.ndarray]:
    """``{side: (T,)}`` the share of each hand's silhouette the camera sees: inside the frame and not behind the
    other hand (the one whose wrist is nearer the camera is in front where they overlap).

    Each hand's skinned mesh is rasterised on a canvas ``margin`` pixels wider than the frame on every side, so that
    the part beyond the frame's edge counts in its whole silhouette.
    """
    model = model or default_hand_model()
    width, height = SIZE
    posed = {hand: posed_hand(model, hand) for hand in ("right", "left")}
    fractions = {hand: np.zeros(FRAMES) for hand in posed}
    for frame in range(FRAMES):
        masks, depth = {}, {}
        for hand, (_, joints, vertices) in posed.items():
            corners = np.round(project(vertices[frame])[model.faces] + margin).astype(np.int32)
            mask = np.zeros((height + 2 * margin, width + 2 * margin), np.uint8)
            cv2.fillPoly(mask, list(corners), 1)
            masks[hand], depth[hand] = mask.astype(bool), joints[frame, 0, 2]
        for hand, mask in masks.items():
            other = next(side for side in masks if side != hand)
            seen = mask.copy()
            if depth[other] < depth[hand]:
                seen &= ~masks[other]
            inside = seen[margin : margin + height, margin : margin + width].sum()
            fractions[hand][frame] = inside / max(mask.sum(), 1)
    return fractions
