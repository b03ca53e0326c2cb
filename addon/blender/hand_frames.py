"""The rest palm and finger frames of a mapped hand, read from an armature's bones (``core.palm`` on real rigs), and
the target armature as ``core.hand_transfer`` takes it (``target_hand``).

A map names, for one side, some of our 16 bones and the target's bones that follow them. The palm frame needs the
hand's direction and two knuckles: the hand bone (the mapped one, or else the bone the fingers hang from) and the
heads of the first bones of the two mapped fingers farthest apart among index, middle, ring and little (index and
little on a full hand). Both rigs use the same two fingers. The fingers' *palm bone* is their nearest common
ancestor: the bone whose pose carries the palm the fingers are seen from (a Mixamo or Unreal hand, a generated Rigify
rig's ``DEF-hand.R``, which follows whichever hand control the IK-FK switch shows).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import bpy
import numpy as np

from ..core import palm
from ..core.hand_transfer import TargetHand
from ..core.retarget import RetargetError
from ..core.skeleton import FINGERS, SIDE_SUFFIX, blender_bone_names
from .keyframes import rest_axes

KNUCKLE_FINGERS = FINGERS[1:]
"""The fingers whose first bones' heads may be the palm's knuckles, from the index side."""


@dataclass(frozen=True)
class HandLayout:
    """Which bones of one mapped side make its palm, as our bone names (``index.01.R`` …).

    Attributes:
        knuckles: the index-side and the little-side knuckle bones (their heads are the knuckles).
        fingers: the mapped finger bones, in ``ARTICULATED_JOINTS`` order.
    """

    knuckles: tuple[str, str]
    fingers: tuple[str, ...]


def hand_layout(pairs: Mapping[str, str], hand: str, rig_name: str) -> HandLayout:
    """The palm's bones of ``pairs`` (``{our bone: target bone}``, one side).

    Raises:
        RetargetError: fewer than two knuckles mapped.
    """
    suffix = SIDE_SUFFIX[hand]
    knuckles = [f"{finger}.01.{suffix}" for finger in KNUCKLE_FINGERS if f"{finger}.01.{suffix}" in pairs]
    if len(knuckles) < 2:
        raise RetargetError(
            f"{rig_name}: the bone map holds {len(knuckles)} of the knuckle bones index.01.{suffix}, "
            f"middle.01.{suffix}, ring.01.{suffix}, little.01.{suffix}; the palm needs two of them"
        )
    fingers = tuple(name for name in blender_bone_names(hand)[1:] if name in pairs)
    return HandLayout((knuckles[0], knuckles[-1]), fingers)


def palm_bone(target: bpy.types.Object, pairs: Mapping[str, str], layout: HandLayout) -> str:
    """The target bone the mapped fingers hang from: the nearest common ancestor of each finger's first mapped bone.

    Raises:
        RetargetError: a finger's first bone has no parent, the fingers share no ancestor, or one finger hangs from
        another's bones.
    """
    bones = target.data.bones
    roots: dict[str, str] = {}
    for ours in layout.fingers:
        roots.setdefault(ours.partition(".")[0], pairs[ours])
    chains = []
    for theirs in roots.values():
        chain = [ancestor.name for ancestor in bones[theirs].parent_recursive]
        if not chain:
            raise RetargetError(f"{target.name}: finger bone {theirs} has no parent, so no hand to hang from")
        chains.append(chain)
    shared = set.intersection(*(set(chain) for chain in chains))
    common = next((name for name in chains[0] if name in shared), None)
    if common is None:
        raise RetargetError(f"{target.name}: the fingers {', '.join(roots.values())} hang from no common bone")
    finger_bones = {pairs[ours] for ours in layout.fingers}
    for theirs, chain in zip(roots.values(), chains, strict=True):
        above = next((name for name in chain if name in finger_bones), None)
        if above is not None:
            raise RetargetError(f"{target.name}: finger bone {theirs} hangs from {above}, another finger's bone")
    return common


def world_rotation(obj: bpy.types.Object) -> np.ndarray:
    """``(3, 3)`` the rotation of an object's world matrix, its scale taken out."""
    return np.array(obj.matrix_world.decompose()[1].to_matrix())


def _heads_tails(rig: bpy.types.Object, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    bones = rig.data.bones
    heads = np.array([bones[name].head_local for name in names], dtype=np.float64).reshape(-1, 3)
    tails = np.array([bones[name].tail_local for name in names], dtype=np.float64).reshape(-1, 3)
    return heads, tails


def rest_palm(rig: bpy.types.Object, hand_bone: str, knuckles: tuple[str, str], hand: str) -> np.ndarray:
    """``(3, 3)`` the rest palm frame in ``rig``'s armature space, from its bones ``hand_bone`` and ``knuckles``
    (their names on ``rig``)."""
    (wrist,), (tail,) = _heads_tails(rig, [hand_bone])
    heads, _ = _heads_tails(rig, list(knuckles))
    return palm.palm_frame(wrist, tail, heads[0], heads[1], hand)


def rest_finger_frames(rig: bpy.types.Object, names: list[str], ours: tuple[str, ...], palm_frame: np.ndarray,
                       hand: str) -> np.ndarray:  # fmt: skip
    """``(N, 3, 3)`` the rest anatomical frames of ``rig``'s bones ``names``, which follow our bones ``ours``."""
    heads, tails = _heads_tails(rig, names)
    thumb = np.array([name.startswith("thumb.") for name in ours])
    return palm.anatomical_frames(heads, tails, palm_frame, thumb, hand)


def target_hand(
    rig: bpy.types.Object, names: list[str], pairs: Mapping[str, str], layout: HandLayout, hand: str
) -> TargetHand:
    """What the transfer needs of the target ``rig`` (``core.hand_transfer.TargetHand``), its bones indexed as
    ``names`` (every bone, parents first), its palm from the mapped hand bone (or else the fingers' palm bone) and
    ``layout``'s knuckles.

    Raises:
        RetargetError: the fingers hang from no common bone (``palm_bone``).
    """
    index = {name: position for position, name in enumerate(names)}
    bones = rig.data.bones
    palm_bone_name = palm_bone(rig, pairs, layout)
    ours = blender_bone_names(hand)[0]
    hand_bone = pairs.get(ours, palm_bone_name)
    palm_rest = rest_palm(rig, hand_bone, (pairs[layout.knuckles[0]], pairs[layout.knuckles[1]]), hand)
    fingers = [pairs[name] for name in layout.fingers]
    return TargetHand(
        rest=rest_axes(rig, tuple(names)),
        heads=np.array([bones[name].head_local for name in names], dtype=np.float64),
        parents=[index[bones[name].parent.name] if bones[name].parent else -1 for name in names],
        world=world_rotation(rig),
        side=hand,
        palm=palm_rest,
        wrist=np.array(bones[hand_bone].head_local, dtype=np.float64),
        knuckles=(index[pairs[layout.knuckles[0]]], index[pairs[layout.knuckles[1]]]),
        palm_bone=index[palm_bone_name],
        hand=index[pairs[ours]] if ours in pairs else -1,
        fingers=[index[name] for name in fingers],
        finger_frames=rest_finger_frames(rig, fingers, layout.fingers, palm_rest, hand),
    )
