"""Vectorised unit-quaternion maths over arrays of shape ``(..., 4)``.

Convention (DESIGN.md): quaternions are ``(w, x, y, z)``, unit, Hamilton product, acting on column
vectors as ``v' = q v q*``; where a sign must be chosen, ``w >= 0``. Rotation vectors (axis-angle)
are ``(..., 3)``: unit axis times the angle in radians. Rotation matrices are ``(..., 3, 3)`` acting on
column vectors, ``v' = R @ v``. Every function broadcasts over leading axes and never loops in Python
over elements.
"""

from __future__ import annotations

import numpy as np

from .frame_blocks import frame_blocks

_EPS = 1e-12


def identity_quat(shape: tuple[int, ...] = ()) -> np.ndarray:
    """``(*shape, 4)`` identity rotations."""
    q = np.zeros((*shape, 4))
    q[..., 0] = 1.0
    return q


def normalize(q: np.ndarray, in_place: bool = False) -> np.ndarray:
    """``(..., 4)`` → unit quaternions; a zero quaternion becomes the identity.

    ``in_place``: ``q`` (a float64 array) is overwritten and returned, for a long sequence's rotations.
    """
    q = _writable(q) if in_place else np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    unit = np.divide(q, np.maximum(norm, _EPS), out=q if in_place else None)
    unit[~(norm[..., 0] > _EPS)] = identity_quat()
    return unit


def _writable(q: np.ndarray) -> np.ndarray:
    """``q`` itself, for a function to overwrite: a float64 array, else ``TypeError`` (a copy would leave it as
    it was)."""
    if not isinstance(q, np.ndarray) or q.dtype != np.float64:
        raise TypeError(f"in place needs a float64 array, got {type(q).__name__} of {getattr(q, 'dtype', None)}")
    return q


def canonical(q: np.ndarray) -> np.ndarray:
    """``(..., 4)`` with the sign chosen so that ``w >= 0`` (same rotation)."""
    flipped = np.array(q, dtype=np.float64)
    return np.negative(flipped, out=flipped, where=flipped[..., :1] < 0.0)


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of ``(..., 4)`` arrays: rotate by ``b`` first, then ``a``."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        axis=-1,
    )


def conjugate(q: np.ndarray) -> np.ndarray:
    """``(w, -x, -y, -z)``: the inverse of a unit quaternion."""
    return np.asarray(q, dtype=np.float64) * np.array([1.0, -1.0, -1.0, -1.0])


def inverse(q: np.ndarray) -> np.ndarray:
    """Inverse of any non-zero ``(..., 4)`` quaternion: conjugate over squared norm."""
    q = np.asarray(q, dtype=np.float64)
    return conjugate(q) / np.maximum(np.sum(q * q, axis=-1, keepdims=True), _EPS)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate ``(..., 3)`` vectors by unit ``(..., 4)`` quaternions (broadcasting).

    Uses ``v' = v + 2w (u × v) + 2 u × (u × v)`` with ``u = (x, y, z)``.
    """
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    w, u = q[..., :1], q[..., 1:]
    uv = np.cross(u, v)
    return v + 2.0 * (w * uv + np.cross(u, uv))


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit ``(..., 4)`` → rotation matrices ``(..., 3, 3)``."""
    w, x, y, z = np.moveaxis(normalize(q), -1, 0)
    return np.stack(
        (
            np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), axis=-1),
            np.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), axis=-1),
            np.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), axis=-1),
        ),
        axis=-2,
    )


def from_matrix(matrix: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` → unit quaternions ``(..., 4)`` with ``w >= 0``.

    Shepperd's method: of the four candidate formulas (one per largest of w², x², y², z²) take, per
    element, the one whose divisor is largest, which keeps it well conditioned for every rotation.
    """
    m = np.asarray(matrix, dtype=np.float64)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    s21, s02, s10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    a01, a02, a12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    # Row k of this symmetric matrix is 4·q_k·(w, x, y, z); its diagonal holds 4·q_k².
    rows = np.stack(
        (
            np.stack((1 + m00 + m11 + m22, s21, s02, s10), axis=-1),
            np.stack((s21, 1 + m00 - m11 - m22, a01, a02), axis=-1),
            np.stack((s02, a01, 1 - m00 + m11 - m22, a12), axis=-1),
            np.stack((s10, a02, a12, 1 - m00 - m11 + m22), axis=-1),
        ),
        axis=-2,
    )
    best = np.argmax(np.diagonal(rows, axis1=-2, axis2=-1), axis=-1)
    chosen = np.take_along_axis(rows, best[..., None, None], axis=-2)[..., 0, :]
    return canonical(normalize(chosen))


def from_axis_angle(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` (axis × angle, radians) → unit quaternions ``(..., 4)``."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(θ/2)/θ → 1/2 − θ²/48 as θ → 0.
    scale = np.where(angle > 1e-8, np.sin(half) / np.maximum(angle, _EPS), 0.5 - angle * angle / 48.0)
    return np.concatenate((np.cos(half), rotvec * scale), axis=-1)


def to_axis_angle(q: np.ndarray) -> np.ndarray:
    """Unit ``(..., 4)`` → rotation vectors ``(..., 3)`` with angle in ``[0, π]``."""
    q = canonical(normalize(q))
    sin_half = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sin_half, q[..., :1])
    # θ/sin(θ/2) → 2 + θ²/12 as θ → 0.
    scale = np.where(sin_half > 1e-8, angle / np.maximum(sin_half, _EPS), 2.0 + angle * angle / 12.0)
    return q[..., 1:] * scale


def from_two_vectors(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Shortest-arc (swing-only) rotation taking direction ``source`` to ``target``, ``(..., 3)`` → ``(..., 4)``.

    For opposite vectors the axis is any one perpendicular to ``source``.
    """
    a = np.asarray(source, dtype=np.float64)
    b = np.asarray(target, dtype=np.float64)
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), _EPS)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), _EPS)
    a, b = np.broadcast_arrays(a, b)
    dot = np.sum(a * b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    # Half-way quaternion (1 + a·b, a × b), normalised; degenerate when a ≈ −b.
    fallback = np.cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    opposite = (1.0 + dot) < 1e-10
    q = np.concatenate((np.where(opposite, 0.0, 1.0 + dot), np.where(opposite, fallback, axis)), axis=-1)
    return normalize(q)


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (radians, ``[0, π]``) of ``a⁻¹ b`` for unit ``(..., 4)`` arrays; sign-invariant."""
    dot = np.abs(np.sum(normalize(a) * normalize(b), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical interpolation from ``a`` (t = 0) to ``b`` (t = 1) along the shorter arc.

    Args:
        a, b: unit ``(..., 4)``.
        t: scalar or array broadcasting against ``a[..., 0]``.
    """
    a = normalize(a)
    b = normalize(b)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0.0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-6
    safe = np.where(near, 1.0, sin_theta)
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(near, t, np.sin(t * theta) / safe)
    return normalize(wa * a + wb * b)


def make_continuous(
    q: np.ndarray, axis: int = 0, in_place: bool = False, previous: np.ndarray | None = None
) -> np.ndarray:
    """Hemisphere continuity along ``axis`` (time): flip signs so consecutive quaternions have a
    non-negative dot product. The first element keeps its sign, or with ``previous`` follows it; rotations are
    unchanged.

    Args:
        q: ``(..., 4)`` with time on ``axis`` (not the last axis).
        in_place: flip the signs in ``q`` (a float64 array) and return it, for a long sequence's rotations.
        previous: the element before the first (``q``'s shape without ``axis``), from an earlier block of the sequence.
    """
    result = _writable(q) if in_place else np.array(q, dtype=np.float64)
    flipped = np.moveaxis(result, axis, 0)  # a view: its sign flips land in ``result``
    if flipped.shape[0] == 0:
        return result
    first_flip = np.zeros(flipped.shape[1:-1], dtype=bool)
    if previous is not None:
        first_flip = np.einsum("...i,...i->...", flipped[0], previous) < 0.0
    step_flips = np.einsum("...i,...i->...", flipped[1:], flipped[:-1]) < 0.0
    # Each element's sign is the parity of the flips up to it.
    parity = np.cumsum(np.concatenate((first_flip[None], step_flips), axis=0), axis=0) % 2 == 1
    np.negative(flipped, out=flipped, where=parity[..., None])
    return result


def make_sequence_continuous(q: np.ndarray) -> np.ndarray:
    """``make_continuous`` in place along axis 0 of a ``(T, ..., 4)`` float64 sequence, a block of frames at a time
    (``frame_blocks``: a sequence on disk stays resident a block at a time); ``q`` is returned."""
    previous = None
    for part in frame_blocks(len(q), q):
        make_continuous(q[part], axis=0, in_place=True, previous=previous)
        previous = q[part.stop - 1].copy()
    return q


def mirror_x(q: np.ndarray) -> np.ndarray:
    """Conjugate rotations by the reflection ``x → −x`` (left ↔ right hand): ``(w, x, y, z) → (w, x, −y, −z)``."""
    return np.asarray(q, dtype=np.float64) * np.array([1.0, 1.0, -1.0, -1.0])
