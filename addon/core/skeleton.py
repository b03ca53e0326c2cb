"""The 21-joint hand skeleton: names, parents, fingers, bones and index maps.

Everything here is derived from a handful of labels so that no index list is typed twice.
Joint order (DESIGN.md, the order of FreiHAND, RHD, MediaPipe and OpenPose, and MPII):

    0 wrist
    1-4   thumb  CMC, MCP, IP, tip
    5-8   index  MCP, PIP, DIP, tip
    9-12  middle MCP, PIP, DIP, tip
    13-16 ring   MCP, PIP, DIP, tip
    17-20 little MCP, PIP, DIP, tip

Bone ``b`` (1..20) runs from ``PARENTS[b]`` to joint ``b`` and is named by its child joint. The 16
*articulated* joints are the wrist and the 15 non-tip finger joints; joint ``j``'s rotation moves the
bone that starts at ``j``. The four index-to-little metacarpals (bones 5, 9, 13, 17) and the thumb's
wrist→CMC bone (1) are rigid with the palm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")
"""Finger names, thumb first, spelled out (``little``, never ``L``)."""

FINGER_JOINT_KINDS: dict[str, tuple[str, ...]] = {
    "thumb": ("cmc", "mcp", "ip", "tip"),
    **{finger: ("mcp", "pip", "dip", "tip") for finger in FINGERS[1:]},
}
"""Each finger's four joints from the palm outwards."""

WRIST = "wrist"


@dataclass(frozen=True)
class Joint:
    """One joint of the 21-joint skeleton.

    Attributes:
        index: position in the DESIGN.md order.
        name: ``"wrist"`` or ``"<finger>_<kind>"`` (e.g. ``"index_pip"``).
        finger: the finger name, or ``None`` for the wrist.
        kind: ``"wrist"``, ``"cmc"``, ``"mcp"``, ``"pip"``, ``"ip"``, ``"dip"`` or ``"tip"``.
        segment: 0 for the wrist, 1..4 along the finger from the palm.
        parent: index of the parent joint, -1 for the wrist.
    """

    index: int
    name: str
    finger: str | None
    kind: str
    segment: int
    parent: int

    @property
    def is_tip(self) -> bool:
        return self.kind == "tip"


def _build_joints() -> tuple[Joint, ...]:
    joints = [Joint(0, WRIST, None, WRIST, 0, -1)]
    for finger in FINGERS:
        parent = 0
        for segment, kind in enumerate(FINGER_JOINT_KINDS[finger], start=1):
            index = len(joints)
            joints.append(Joint(index, f"{finger}_{kind}", finger, kind, segment, parent))
            parent = index
    return tuple(joints)


JOINTS: tuple[Joint, ...] = _build_joints()
NUM_JOINTS: int = len(JOINTS)
JOINT_NAMES: tuple[str, ...] = tuple(joint.name for joint in JOINTS)
JOINT_INDEX: dict[str, int] = {name: index for index, name in enumerate(JOINT_NAMES)}
PARENTS: np.ndarray = np.array([joint.parent for joint in JOINTS], dtype=np.int64)
"""(21,) parent joint index, -1 for the wrist. Parents always precede children."""

BONES: tuple[int, ...] = tuple(joint.index for joint in JOINTS if joint.parent >= 0)
"""The 20 bones, each named by its child joint index."""

ROOT_JOINT: int = JOINT_INDEX["middle_mcp"]
"""Joint that DetNet's xyz is relative to."""

REFERENCE_BONE: tuple[int, int] = (JOINT_INDEX[WRIST], JOINT_INDEX["middle_mcp"])
"""(parent, child) of the bone whose length normalises DetNet's xyz: wrist → middle MCP."""

TIP_JOINTS: tuple[int, ...] = tuple(joint.index for joint in JOINTS if joint.is_tip)
"""The 5 fingertips, thumb first."""

ARTICULATED_JOINTS: tuple[int, ...] = tuple(joint.index for joint in JOINTS if not joint.is_tip)
"""The 16 joints that carry a rotation (wrist + 15 finger joints), in DESIGN order."""

PALM_BONES: tuple[int, ...] = tuple(joint.index for joint in JOINTS if joint.segment == 1)
"""Bones rigid with the palm: wrist → first joint of each finger (thumb CMC, index..little MCP)."""


def _first_child(joint: int) -> int:
    return next(other.index for other in JOINTS if other.parent == joint)


ARTICULATED_TAIL: np.ndarray = np.array(
    [REFERENCE_BONE[1] if joint == 0 else _first_child(joint) for joint in ARTICULATED_JOINTS], dtype=np.int64
)
"""(16,) for each articulated joint, the joint at the tail of the bone that starts there (the Blender
bone's tail). The wrist's bone runs along the reference bone, wrist → middle MCP."""

ARTICULATED_ROTATION: np.ndarray = np.where(np.array(ARTICULATED_JOINTS) == 0, 0, ARTICULATED_TAIL)
"""(16,) index into a ``(21, 4)`` global-rotation array of each articulated joint's rotation: the
rotation of the bone that starts at it, and for the wrist its own entry 0 (which the palm bones share)."""


# --- Blender bone names --------------------------------------------------------------------------

SIDE_SUFFIX: dict[str, str] = {"right": "R", "left": "L"}


def blender_bone_name(articulated_joint: int, hand: str = "right") -> str:
    """Blender's mirror-friendly name of the bone that starts at an articulated joint.

    The wrist's bone is ``hand.R``; finger bones are ``<finger>.0<segment>.R`` with segment 1 the
    bone starting at the finger's first articulated joint (thumb CMC, or the MCP of the others).

    Args:
        articulated_joint: a joint index in ``ARTICULATED_JOINTS``.
        hand: ``"right"`` or ``"left"``.
    """
    joint = JOINTS[articulated_joint]
    if joint.is_tip:
        raise ValueError(f"joint {joint.name} is a fingertip and starts no bone")
    suffix = SIDE_SUFFIX[hand]
    if joint.finger is None:
        return f"hand.{suffix}"
    return f"{joint.finger}.{joint.segment:02d}.{suffix}"


def blender_bone_names(hand: str = "right") -> tuple[str, ...]:
    """(16,) bone names in ``ARTICULATED_JOINTS`` order."""
    return tuple(blender_bone_name(joint, hand) for joint in ARTICULATED_JOINTS)


# --- other joint orders --------------------------------------------------------------------------

_SHORT_FINGER = {"thumb": "T", "index": "I", "middle": "M", "ring": "R", "little": "L"}


def _short_label(joint: Joint) -> str:
    """minimal-hand's labels: ``W`` and finger letter + 0-based segment (``I0`` = index MCP)."""
    return "W" if joint.finger is None else f"{_SHORT_FINGER[joint.finger]}{joint.segment - 1}"


MANO_FINGER_ORDER: tuple[str, ...] = ("index", "middle", "little", "ring", "thumb")
"""MANO's finger order (its 16 joints: wrist, then three joints of each finger in this order)."""


def _mano_order() -> tuple[int, ...]:
    by_finger = {finger: [j.index for j in JOINTS if j.finger == finger] for finger in FINGERS}
    articulated = [0] + [j for f in MANO_FINGER_ORDER for j in by_finger[f][:3]]
    tips = [by_finger[f][3] for f in MANO_FINGER_ORDER]
    return tuple(articulated + tips)


MANO_TO_JOINT: np.ndarray = np.array(_mano_order(), dtype=np.int64)
"""(21,) DESIGN index of each entry in MANO's order extended with tips (MANO's 16 joints, then the
fingertips index, middle, little, ring, thumb, as minimal-hand labels them). ``ours = mano[JOINT_TO_MANO]``
and ``mano = ours[MANO_TO_JOINT]``."""

JOINT_TO_MANO: np.ndarray = np.argsort(MANO_TO_JOINT)
"""(21,) MANO-order index of each DESIGN joint."""

MANO_LABELS: tuple[str, ...] = tuple(_short_label(JOINTS[j]) for j in MANO_TO_JOINT)
MPII_LABELS: tuple[str, ...] = tuple(_short_label(joint) for joint in JOINTS)
"""minimal-hand's MPII labels; the MPII order is the DESIGN order, so its map is the identity."""


def order_from_labels(labels: tuple[str, ...] | list[str]) -> np.ndarray:
    """DESIGN index of each label in another convention's order (``W``, ``T0``…``L3``).

    Returns:
        (len(labels),) int64; ``ours_in_their_order = ours[result]``.
    """
    lookup = {_short_label(joint): joint.index for joint in JOINTS}
    try:
        return np.array([lookup[label] for label in labels], dtype=np.int64)
    except KeyError as error:
        raise ValueError(f"unknown joint label {error.args[0]!r}; expected one of {sorted(lookup)}") from None


MPII_TO_JOINT: np.ndarray = order_from_labels(MPII_LABELS)
MANO_ARTICULATED_TO_JOINT: np.ndarray = MANO_TO_JOINT[:16]
"""(16,) DESIGN index of each of MANO's 16 joints (the order of its skinning weights and J_regressor)."""
