"""The wrist's camera-space position from the 2D joints and the metric 3D joints: a perspective-n-point solve.

DetNet's xyz is already in camera axes (DESIGN.md), so the hand's rotation relative to the camera is known
and only its translation ``t`` is not: a PnP with the rotation fixed. Each joint ``P = (X, Y, Z)`` (metres,
camera axes, any common origin) seen at pixel ``(u, v)`` through the pinhole ``K`` gives two equations that
are *linear* in ``t``::

    u = f (X + t_x) / (Z + t_z) + c_x   ⇔   f t_x − (u − c_x) t_z = (u − c_x) Z − f X
    v = f (Y + t_y) / (Z + t_z) + c_y   ⇔   f t_y − (v − c_y) t_z = (v − c_y) Z − f Y

Each residual of these equations is the reprojection error times the joint's depth ``Z + t_z``, so solving
the 42 equations by weighted least squares with weights ``confidence / depth²`` (the depth taken from the
previous solve, a few rounds) minimises the confidence-weighted squared reprojection error. A full 6-DoF PnP
(``cv2.solvePnP``) would re-estimate the rotation as well, and a hand posed with ``quat_global`` at its
``t`` would then no longer reproject onto the image. All frames are solved at once.

The camera: principal point at the image centre, square pixels, focal length from the user or from
``DEFAULT_FOV_DEGREES``.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.skeleton import JOINT_INDEX

DEFAULT_FOV_DEGREES = 60.0
"""Field of view assumed across the image's longer side when no focal length is given: a phone's main camera
or a webcam is 60–75°; footage from a longer lens places the hand too close (its depth scales with the focal
length, its 2D position does not)."""

REFINE_ROUNDS = 3
"""Reweighted least-squares rounds (the first uses unit depth)."""

_WRIST = JOINT_INDEX["wrist"]


def focal_from_fov(image_size: tuple[int, int], fov_degrees: float = DEFAULT_FOV_DEGREES) -> float:
    """Focal length in pixels of a pinhole whose field of view across the longer image side is ``fov_degrees``."""
    if not 0.0 < fov_degrees < 180.0:
        raise ValueError(f"field of view must be in (0, 180) degrees, got {fov_degrees}")
    return 0.5 * max(image_size) / math.tan(math.radians(fov_degrees) / 2.0)


def camera_matrix(image_size: tuple[int, int], focal: float) -> np.ndarray:
    """``(3, 3)`` intrinsics ``K``: focal ``focal`` px on both axes, principal point at the image centre."""
    width, height = image_size
    return np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def project(xyz: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """``(..., J, 3)`` camera-space points (OpenCV axes) → ``(..., J, 2)`` pixels through ``(..., 3, 3)`` ``K``."""
    image = np.einsum("...ij,...kj->...ki", intrinsics, xyz)
    return image[..., :2] / image[..., 2:]


def solve_translation(
    uv: np.ndarray, joints: np.ndarray, camera: np.ndarray, confidence: np.ndarray | None = None
) -> np.ndarray:
    """The translation placing known-rotation 3D joints onto their pixels (module docstring).

    Args:
        uv: ``(T, J, 2)`` pixels (pixel centres at integers).
        joints: ``(T, J, 3)`` metres, camera axes, relative to any per-frame origin.
        camera: ``(3, 3)`` intrinsics.
        confidence: ``(T, J)`` weights (all 1 if omitted); a frame with none still gets a finite answer.

    Returns:
        ``(T, 3)`` translation ``t``, metres: joint ``j`` is at ``joints[:, j] + t`` in the camera frame.
    """
    uv = np.asarray(uv, dtype=np.float64)
    joints = np.asarray(joints, dtype=np.float64)
    weights = np.ones(uv.shape[:2]) if confidence is None else np.asarray(confidence, dtype=np.float64)
    # A floor keeps every frame's system regular, even one whose joints all have zero confidence.
    weights = np.maximum(weights, 1e-6)
    fx, fy, cx, cy = camera[0, 0], camera[1, 1], camera[0, 2], camera[1, 2]
    du, dv = uv[..., 0] - cx, uv[..., 1] - cy
    x, y, z = np.moveaxis(joints, -1, 0)
    zeros = np.zeros_like(du)
    rows_u = np.stack((np.full_like(du, fx), zeros, -du), axis=-1)
    rows_v = np.stack((zeros, np.full_like(dv, fy), -dv), axis=-1)
    matrix = np.concatenate((rows_u, rows_v), axis=1)  # (T, 2J, 3)
    target = np.concatenate((du * z - fx * x, dv * z - fy * y), axis=1)  # (T, 2J)
    depth = np.ones_like(z)
    translation = np.zeros((len(uv), 3))
    for _ in range(REFINE_ROUNDS):
        w = np.tile(weights / np.maximum(np.abs(depth), 1e-3) ** 2, 2)
        normal = np.einsum("tki,tk,tkj->tij", matrix, w, matrix)
        normal += 1e-12 * np.trace(normal, axis1=1, axis2=2)[:, None, None] * np.eye(3)
        translation = np.linalg.solve(normal, np.einsum("tki,tk,tk->ti", matrix, w, target)[..., None])[..., 0]
        depth = z + translation[:, 2:3]
    return translation


def place_wrist(
    uv: np.ndarray,
    xyz: np.ndarray,
    reference_length: float,
    image_size: tuple[int, int],
    focal: float | None = None,
    confidence: np.ndarray | None = None,
) -> np.ndarray:
    """The wrist's camera-space position per frame (``root_cam``).

    Args:
        uv: ``(T, 21, 2)`` joint pixels in the original frame.
        xyz: ``(T, 21, 3)`` DetNet's normalised joints (camera axes, middle-MCP relative, reference bone = 1).
        reference_length: the fitted hand's wrist → middle-MCP length, metres (scales xyz to metres).
        image_size: ``(width, height)``, pixels.
        focal: focal length in pixels; ``None`` assumes ``DEFAULT_FOV_DEGREES``.
        confidence: ``(T, 21)`` per-joint weights.

    Returns:
        ``(T, 3)`` float64 wrist positions, metres, OpenCV camera axes (x right, y down, z forward).
    """
    focal = focal or focal_from_fov(image_size)
    metric = np.asarray(xyz, dtype=np.float64) * reference_length
    translation = solve_translation(uv, metric, camera_matrix(image_size, focal), confidence)
    return metric[:, _WRIST] + translation
