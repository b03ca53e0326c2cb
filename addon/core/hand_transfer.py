"""A captured hand carried onto another rig's bones (no bpy): the fingers relative to the palm, the wrist by mode.

Rotations are ``(3, 3)`` matrices acting on column vectors, (w, x, y, z) quaternions where stored; each rig's frames
are in its own armature space, ``W`` its object's world rotation. ``B`` is a bone's rest frame (``Bone.matrix_local``),
``P`` its posed frame and ``L`` its pose rotation, related by Blender's ``P_b = P_q B_q⁻¹ B_b L_b`` (``q`` the parent;
``P_b = B_b L_b`` at a root). Palm frames ``H`` and anatomical frames ``A`` are ``core.palm``'s.

**Fingers.** On our rig, ``H_s(t)`` and each finger bone's ``A_s(t)`` ride on their bones (``palm.carried``), so
``X_b(t) = H_s(t)⁻¹ A_s(t)`` is the bone seen from the palm: free of rolls, rest directions and where the hand points.
On the target the palm frame is taken as posed (``TargetHand.posed_palm``): the wrist and the hand direction ride
on the bone the fingers hang from (the *palm bone* ``p``), the knuckles sit where the bones between ``p`` and them
put them (a metacarpal turned to cup the palm moves one); with a rigid palm ``H_t(t) = P_p(t) B_p⁻¹ H_t`` (``H_t``
the rest palm frame). The bone's wanted anatomical frame is ``H_t(t) X_b(t)``, hence its frame
``P*_b = H_t(t) X_b(t) G_b⁻¹`` with ``G_b = B_b⁻¹ A_t`` (its rest anatomical frame in its own axes): its direction
in the palm frame is ours exactly and its flexion axis goes where ours goes, whatever its roll, its rest curl or the
object's transform. Then ``L_b = (P_q B_q⁻¹ B_b)⁻¹ P*_b``, with ``P_q`` the parent's posed frame: solved before it,
carried by its pose rotation below a solved bone (a metacarpal between a keyed hand and a finger), or the evaluated
frame otherwise (an arm, the hand in ``fingers`` mode, a Rigify rig's ``DEF-hand``).

**Wrist modes** (``WRIST_MODES``), with ``h`` the target's hand bone and ``K_h(t) = P_h(t)⁻¹ H_t(t)`` the palm
frame in its axes as the rig holds them before these keys (``B_h⁻¹ H_t`` for a palm at rest):

- ``fingers``: the hand keeps its own pose; the fingers follow the palm wherever the rig puts it.
- ``relative``: our palm's turn since the first frame, in its own axes, ``Δ(t) = H_s(0)⁻¹ H_s(t)``, turns the
  target's palm about its own axes from where the target's pose ``L⁰_h`` holds it: ``L_h = L⁰_h K_h Δ(t) K_h⁻¹``.
  That holds under any parent (a forearm, an IK control), so the hand moves in its own arm's frame.
- ``camera``: the palm's world orientation copied, ``P*_h = W_t⁻¹ W_s H_s(t) K_h⁻¹`` (a floating hand).

A limit cuts a pose rotation's angle; the bone's frame is then recomputed from the cut ``L``, so the bones below
still take their own wanted frames.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from . import palm, rotations
from .retarget import RetargetError

WRIST_MODES: tuple[str, ...] = ("fingers", "relative", "camera")
"""What happens to the target's hand bone (module docstring); ``fingers`` is the default for characters."""


def _transposed(matrices: np.ndarray) -> np.ndarray:
    return np.swapaxes(matrices, -1, -2)


@dataclass(frozen=True)
class TargetHand:
    """What the transfer needs of the target armature, in its armature space, its bones ordered parents first.

    Attributes:
        rest: ``(M, 3, 3)`` every bone's rest frame.
        heads: ``(M, 3)`` every bone's rest head.
        parents: ``(M,)`` parent index, ``-1`` for a root.
        world: ``(3, 3)`` the object's world rotation (its scale taken out).
        side: ``"right"`` or ``"left"``.
        palm: ``(3, 3)`` the rest palm frame ``H_t``.
        wrist: ``(3,)`` the rest wrist (the hand bone's head).
        knuckles: the index-side and little-side finger bones whose heads are the knuckles.
        palm_bone: the bone the mapped fingers hang from (their nearest common ancestor).
        hand: the mapped hand bone, or ``-1`` when the map leaves it out.
        fingers: ``(N,)`` the mapped finger bones.
        finger_frames: ``(N, 3, 3)`` their rest anatomical frames ``A_t``.
    """

    rest: np.ndarray
    heads: np.ndarray
    parents: Sequence[int]
    world: np.ndarray
    side: str
    palm: np.ndarray
    wrist: np.ndarray
    knuckles: tuple[int, int]
    palm_bone: int
    hand: int
    fingers: Sequence[int]
    finger_frames: np.ndarray

    def posed_palm(self, posed: Mapping[int, np.ndarray]) -> np.ndarray:
        """``(T, 3, 3)`` the palm frame as posed: the wrist and hand direction carried by the palm bone, the
        knuckles where the bones between it and them put them (a metacarpal turned to cup the palm moves one).

        Args:
            posed: ``{bone: (T, 3, 3) posed frame}`` holding the palm bone and every bone below it above the knuckles.
        """
        bone = self.palm_bone
        carry = posed[bone] @ self.rest[bone].T
        wrist = carry @ (self.wrist - self.heads[bone])
        points = []
        for knuckle in self.knuckles:
            point = np.zeros_like(wrist)
            while knuckle != bone:
                parent = int(self.parents[knuckle])
                point = point + posed[parent] @ self.rest[parent].T @ (self.heads[knuckle] - self.heads[parent])
                knuckle = parent
            points.append(point)
        return palm.palm_frame(wrist, wrist + carry @ self.palm[:, 0], points[0], points[1], self.side)


def clamp_angle(q: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """``(..., 4)`` rotations with their angle cut to ``limit`` (``(...,)`` radians, ``inf`` for none), same axis."""
    q = rotations.canonical(rotations.normalize(q))
    half = np.minimum(np.arccos(np.clip(q[..., 0], -1.0, 1.0)), 0.5 * np.asarray(limit, dtype=np.float64))
    axis = q[..., 1:] / np.maximum(np.linalg.norm(q[..., 1:], axis=-1, keepdims=True), 1e-12)
    return np.concatenate((np.cos(half)[..., None], np.sin(half)[..., None] * axis), axis=-1)


def posed_rotations(rest: np.ndarray, parents: Sequence[int], local: np.ndarray) -> np.ndarray:
    """Blender's pose evaluation, rotations only: ``(T, M, 3, 3)`` armature-space posed bone frames.

    ``P_b = P_p · B_p⁻¹ B_b · L_b`` (``P_b = B_b L_b`` at a root), with ``B`` the rest frames (``Bone.matrix_local``).

    Args:
        rest: ``(M, 3, 3)`` rest frames, armature space.
        parents: ``(M,)`` parent index, ``-1`` for a root; parents precede children.
        local: ``(T, M, 4)`` pose-bone rotations (``rotation_quaternion``).
    """
    local = rotations.to_matrix(local)
    posed = np.empty_like(local)
    for bone, parent in enumerate(parents):
        offset = rest[bone] if parent < 0 else posed[:, parent] @ rest[parent].T @ rest[bone]
        posed[:, bone] = offset @ local[:, bone]
    return posed


def transfer_rotations(
    source_palm: np.ndarray,
    source_fingers: np.ndarray,
    source_world: np.ndarray,
    target: TargetHand,
    wrist: str,
    evaluated: np.ndarray,
    basis: np.ndarray,
    limits: np.ndarray | None = None,
) -> np.ndarray:
    """Pose rotations of the target's keyed bones: its hand first when ``wrist`` keys it, then ``target.fingers``.

    Args:
        source_palm: ``(T, 3, 3)`` our posed palm frame ``H_s(t)``, our armature space.
        source_fingers: ``(T, N, 3, 3)`` our posed anatomical frames of the bones paired with ``target.fingers``.
        source_world: ``(3, 3)`` our rig's world rotation (read in ``camera`` mode).
        target: the target armature.
        wrist: one of ``WRIST_MODES``; ``relative`` and ``camera`` need ``target.hand``.
        evaluated: ``(T or 1, M, 3, 3)`` the target's evaluated posed frames, read for bones with nothing solved
            above them.
        basis: ``(T or 1, M, 4)`` the target's pose rotations before these keys: read below a solved bone, and for
            the hand's own pose ``L⁰_h`` in ``relative`` mode.
        limits: ``(K,)`` the largest angle (radians) of each keyed bone's pose rotation, ``inf`` for none.

    Returns:
        ``(T, K, 4)`` unit (w, x, y, z), ``w ≥ 0`` on the first frame and continuous in time.
    """
    if wrist not in WRIST_MODES:
        raise RetargetError(f"wrist mode {wrist!r}; expected one of {', '.join(WRIST_MODES)}")
    keys_hand = wrist != "fingers"
    if keys_hand and target.hand < 0:
        raise RetargetError(f"wrist mode {wrist!r} needs the target's hand bone in the bone map")
    frames = source_palm.shape[0]
    solved = {target.hand: 0} if keys_hand else {}
    solved.update({int(bone): column + keys_hand for column, bone in enumerate(target.fingers)})
    limits = np.full(len(solved), np.inf) if limits is None else np.asarray(limits, dtype=np.float64)
    rest = target.rest
    seen_from_palm = _transposed(source_palm)[:, None] @ source_fingers
    in_palm = seen_from_palm @ _transposed(_transposed(rest[list(target.fingers)]) @ target.finger_frames)
    basis = np.broadcast_to(basis, (frames, *np.shape(basis)[1:]))
    evaluated = np.broadcast_to(evaluated, (frames, *np.shape(evaluated)[1:]))
    hand_local = hand_posed = None
    needed = _with_ancestors([*solved, target.palm_bone], target.parents)
    if keys_hand:
        held = target.posed_palm({bone: evaluated[:, bone] for bone in needed})
        palm_in_hand = _transposed(evaluated[:, target.hand]) @ held
        if wrist == "relative":
            turn = source_palm[0].T @ source_palm
            hand_local = rotations.to_matrix(basis[:, target.hand]) @ palm_in_hand @ turn @ _transposed(palm_in_hand)
        else:
            hand_posed = target.world.T @ source_world @ source_palm @ _transposed(palm_in_hand)
    fingers = set(solved) - {target.hand}
    in_fingers = np.zeros(len(target.parents), dtype=bool)
    for bone, parent in enumerate(target.parents):
        in_fingers[bone] = bone in fingers or (parent >= 0 and in_fingers[parent])
    # The palm bone and the bones up to the knuckles first: the palm frame needs them all before any finger.
    order = [bone for bone in range(len(target.parents)) if bone in needed and not in_fingers[bone]]
    order += [bone for bone in range(len(target.parents)) if bone in needed and in_fingers[bone]]
    below_solved = np.zeros(len(target.parents), dtype=bool)
    posed: dict[int, np.ndarray] = {}
    palm_now = None
    result = np.empty((frames, len(solved), 4))
    for bone in order:
        parent = int(target.parents[bone])
        below_solved[bone] = parent >= 0 and (below_solved[parent] or parent in solved)
        offset = rest[bone] if parent < 0 else posed[parent] @ rest[parent].T @ rest[bone]
        if bone in solved:
            column = solved[bone]
            if bone in fingers:
                palm_now = target.posed_palm(posed) if palm_now is None else palm_now
                local = _transposed(offset) @ palm_now @ in_palm[:, column - keys_hand]
            else:
                local = hand_local if hand_posed is None else _transposed(offset) @ hand_posed
            result[:, column] = clamp_angle(rotations.from_matrix(local), limits[column])
            posed[bone] = offset @ rotations.to_matrix(result[:, column])
        elif below_solved[bone]:
            posed[bone] = offset @ rotations.to_matrix(basis[:, bone])
        else:
            posed[bone] = evaluated[:, bone]
    return rotations.make_continuous(rotations.canonical(result), axis=0)


def _with_ancestors(bones: Sequence[int], parents: Sequence[int]) -> set[int]:
    needed: set[int] = set()
    for bone in bones:
        while bone >= 0 and bone not in needed:
            needed.add(int(bone))
            bone = int(parents[bone])
    return needed
