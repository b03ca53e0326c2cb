"""Character rigs built the way riggers build them, and what an animator sees of their hands.

``build_character`` makes a body with two arms and hands in a T-pose (right arm along −X, palms down, the character
facing −Y) or turned from it (an A-pose, a small turn), named after a rig family (Mixamo, Unreal, VRM), with bone
rolls of zero or at random, under any object transform (an FBX import: 90° about X, scale 0.01, the bones in
centimetres). Its rest shape is unlike our rig's: other proportions, fingers curled 5–20° at rest and splayed, a thumb
pointing forward and down.

``observe`` measures a posed hand over frames in world space from where its bones are, never from their rolls: the
palm frame (the hand direction from the hand bone, the palmar normal from the wrist and the index and little
knuckles), each finger bone's direction in it and the side the fingertips are on; ``compare`` sets the target's hand
against ours.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Euler, Matrix

from addon.core.skeleton import FINGERS, blender_bone_names

SIDE_SIGN = {"right": -1.0, "left": 1.0}
"""A character faces −Y, so its right hand is on −X and its left on +X."""


@dataclass(frozen=True)
class Naming:
    """A rig family's bone names: ``arm(side)`` gives shoulder, upper arm, forearm and hand; ``metacarpal(side,
    finger)`` the bone a finger hangs from (``None``: fingers hang from the hand); ``finger(side, finger, k)`` the
    k-th bone (1..3 from the palm; the thumb's first is its metacarpal)."""

    body: tuple[str, str, str]
    arm: Callable[[str], list[str]]
    metacarpal: Callable[[str, str], str] | None
    finger: Callable[[str, str, int], str]


def _mixamo_finger(prefix: str) -> Callable[[str, str, int], str]:
    return lambda s, finger, k: f"{prefix}{s.title()}Hand{finger.title().replace('Little', 'Pinky')}{k}"


MIXAMO = Naming(
    ("mixamorig:Hips", "mixamorig:Spine", "mixamorig:Head"),
    lambda s: [f"mixamorig:{s.title()}{part}" for part in ("Shoulder", "Arm", "ForeArm", "Hand")],
    None,
    _mixamo_finger("mixamorig:"),
)
MIXAMO_BARE = Naming(
    ("Hips", "Spine", "Head"),
    lambda s: [f"{s.title()}{part}" for part in ("Shoulder", "Arm", "ForeArm", "Hand")],
    None,
    _mixamo_finger(""),
)
UNREAL = Naming(
    ("pelvis", "spine_01", "head"),
    lambda s: [f"{part}_{s[0]}" for part in ("clavicle", "upperarm", "lowerarm", "hand")],
    lambda s, finger: f"{finger.replace('little', 'pinky')}_metacarpal_{s[0]}",
    lambda s, finger, k: f"{finger.replace('little', 'pinky')}_{k:02d}_{s[0]}",
)
VRM = Naming(
    ("J_Bip_C_Hips", "J_Bip_C_Spine", "J_Bip_C_Head"),
    lambda s: [f"J_Bip_{s[0].upper()}_{part}" for part in ("Shoulder", "UpperArm", "LowerArm", "Hand")],
    None,
    lambda s, finger, k: f"J_Bip_{s[0].upper()}_{finger.title()}{k}",
)

# A right hand in its own frame: a along the hand, b palmar, c towards the thumb (metres).
_KNUCKLES = {"index": (0.085, 0.0, 0.030), "middle": (0.09, 0.0, 0.010), "ring": (0.085, 0.0, -0.010),
             "little": (0.075, 0.0, -0.028), "thumb": (0.02, 0.012, 0.022)}  # fmt: skip
_FINGER_LENGTHS = (0.042, 0.026, 0.02)
_THUMB_LENGTHS = (0.038, 0.03, 0.025)


def turn(axis: Sequence[float], degrees: float) -> np.ndarray:
    """``(3, 3)`` the rotation by ``degrees`` about ``axis`` (right-handed)."""
    return np.array(Matrix.Rotation(np.radians(degrees), 3, tuple(axis)))


BoneSpec = tuple[str, np.ndarray, np.ndarray, str, bool]
"""A bone to build: name, head and tail in world space, parent name, connected."""


def _arm_and_hand(naming: Naming, side: str, arm_turn: np.ndarray, draws: list, parent: str) -> list[BoneSpec]:
    """One side's arm and hand in world space: the right side built, then turned about the shoulder and, on the
    left, mirrored in x. ``draws`` holds each finger's (length scales, rest curls, splay degrees)."""
    mirror = np.diag([1.0, 1.0, 1.0] if side == "right" else [-1.0, 1.0, 1.0])
    shoulder = np.array([-0.05, 0.0, 1.4])

    def place(point: np.ndarray) -> np.ndarray:
        return mirror @ (shoulder + arm_turn @ (np.asarray(point, dtype=np.float64) - shoulder))

    specs: list[BoneSpec] = []
    for number, (name, (a, b)) in enumerate(
        zip(naming.arm(side), ((0.05, 0.15), (0.15, 0.42), (0.42, 0.68), (0.68, 0.76)), strict=True)
    ):
        specs.append((name, place([-a, 0, 1.4]), place([-b, 0, 1.4]), parent, number > 0))
        parent = name
    hand = parent
    wrist = np.array([-0.68, 0.0, 1.4])
    along, palmar, thumbward = np.array([-1.0, 0, 0]), np.array([0, 0, -1.0]), np.array([0, -1.0, 0])
    frame = np.stack((along, palmar, thumbward), axis=-1)
    for finger, (scales, curls, splay) in zip(FINGERS, draws, strict=True):
        head = wrist + frame @ np.array(_KNUCKLES[finger])
        direction = frame @ np.array([0.55, 0.35, 0.75]) if finger == "thumb" else turn(palmar, splay) @ along
        direction = direction / np.linalg.norm(direction)
        bend = np.cross(direction, palmar)
        attach = hand
        if naming.metacarpal is not None and finger != "thumb":
            attach = naming.metacarpal(side, finger)
            specs.append((attach, place(wrist + 0.3 * (head - wrist)), place(head), hand, False))
        lengths = scales * np.array(_THUMB_LENGTHS if finger == "thumb" else _FINGER_LENGTHS)
        for k, (length, curl) in enumerate(zip(lengths, curls, strict=True), 1):
            direction = turn(bend, np.degrees(curl)) @ direction
            tail = head + length * direction
            name = naming.finger(side, finger, k)
            specs.append((name, place(head), place(tail), attach, k > 1))
            attach, head = name, tail
    return specs


def build_character(
    naming: Naming,
    seed: int = 0,
    *,
    arm_turn: np.ndarray | None = None,
    random_rolls: bool = True,
    rotation: tuple[float, float, float] = (0.0, 0.0, 0.0),
    scale: float = 1.0,
) -> bpy.types.Object:
    """A body with both arms and hands (module docstring), its bones placed in world space and then expressed in
    the object's frame, so the rest pose an animator sees is the same under any object transform.

    Args:
        naming: the bone names.
        seed: draws the finger lengths (0.8–1.25×), rest curls (5–20° a joint), splay (±4°) and rolls.
        arm_turn: ``(3, 3)`` turns the right arm and hand about the shoulder from the T-pose (the left arm mirrors
            it); ``None`` for none.
        random_rolls: every bone's roll drawn in [−π, π]; otherwise 0.
        rotation: the object's XYZ Euler angles (radians).
        scale: the object's uniform scale; the bones are ``1/scale`` as long in its frame.
    """
    rng = np.random.default_rng(seed)
    armature = bpy.data.armatures.new("Body")
    rig = bpy.data.objects.new(naming.body[0].split(":")[-1] + "_rig", armature)
    bpy.context.scene.collection.objects.link(rig)
    rig.location, rig.rotation_euler, rig.scale = (0.3, -1.0, 0.2), rotation, (scale,) * 3
    to_object = np.array(Matrix.LocRotScale(rig.location, Euler(rotation), rig.scale).inverted())
    arm_turn = np.eye(3) if arm_turn is None else np.asarray(arm_turn, dtype=np.float64)
    draws = [(rng.uniform(0.8, 1.25, 3), np.radians(rng.uniform(5.0, 20.0, 3)), rng.uniform(-4, 4)) for _ in FINGERS]
    body = [
        (naming.body[0], np.array([0, 0, 1.0]), np.array([0, 0, 1.1]), "", False),
        (naming.body[1], np.array([0, 0, 1.1]), np.array([0, 0, 1.4]), naming.body[0], True),
        (naming.body[2], np.array([0, 0, 1.5]), np.array([0, 0, 1.7]), naming.body[1], False),
    ]
    specs = body + [spec for side in SIDE_SIGN for spec in _arm_and_hand(naming, side, arm_turn, draws, naming.body[1])]
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    edit_bones = armature.edit_bones
    for name, head, tail, parent, connect in specs:
        edit = edit_bones.new(name)
        edit.head, edit.tail = ((to_object @ np.append(point, 1.0))[:3].tolist() for point in (head, tail))
        edit.roll = rng.uniform(-np.pi, np.pi) if random_rolls else 0.0
        edit.parent = edit_bones[parent] if parent else None
        edit.use_connect = connect
    bpy.ops.object.mode_set(mode="OBJECT")
    return rig


def deform_bones(pairs: Mapping[str, str]) -> dict[str, str]:
    """A generated Rigify rig's mapped controls (``pairs``' values) → the deform bones that show them. (The forearm
    watched with them is ``ORG-forearm``: ``DEF-hand``'s parent, ``DEF-forearm.R.001``, twists along with the hand.)"""
    return {theirs: "DEF-" + theirs.replace("hand_fk", "hand").replace("hand_ik", "hand") for theirs in pairs.values()}


# --- what an animator sees ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HandBones:
    """The bones an animator looks at on one hand: the hand, the index and little knuckles' bones, every finger
    bone in our order (``blender_bone_names(side)[1:]``), the four fingers' last bones, and the forearm (``""``: the
    hand's parent, or the object for a root)."""

    hand: str
    index: str
    little: str
    fingers: tuple[str, ...]
    tips: tuple[str, ...]
    arm: str = ""


def hand_bones(pairs: Mapping[str, str], side: str, arm: str = "") -> HandBones:
    """``HandBones`` of a rig whose bones follow ours as ``pairs`` says (``{our bone: theirs}``: the hand, index.01
    and little.01 at least; the finger bones and tips are those mapped)."""
    ours = blender_bone_names(side)
    suffix = ours[0][-1]
    tips = [f"{finger}.03.{suffix}" for finger in FINGERS[1:]]
    return HandBones(
        pairs[ours[0]],
        pairs[f"index.01.{suffix}"],
        pairs[f"little.01.{suffix}"],
        tuple(pairs[name] for name in ours[1:] if name in pairs),
        tuple(pairs[name] for name in tips if name in pairs),
        arm,
    )


OUR_BONES = {side: hand_bones({name: name for name in blender_bone_names(side)}, side) for side in SIDE_SIGN}


@dataclass(frozen=True)
class HandPose:
    """A hand seen over frames, in world space (``T`` frames).

    Attributes:
        palm: ``(T, 3, 3)`` the palm frame: columns the hand direction (hand bone head → tail), the palmar normal
            (of the wrist and the index and little knuckles, made orthogonal to it) and their cross product.
        fingers: ``(T, N, 3)`` each finger bone's unit direction in the palm frame.
        tips: ``(T, F)`` how far each fingertip (index … little, those mapped) lies on the palm side of the wrist, in
            hand-bone lengths.
        hand: ``(T, 4, 4)`` the hand bone's pose matrix (armature space).
        arm: ``(T, 3, 3)`` the forearm's world rotation (``HandBones.arm``).
    """

    palm: np.ndarray
    fingers: np.ndarray
    tips: np.ndarray
    hand: np.ndarray
    arm: np.ndarray


def _world_points(rig: bpy.types.Object, names: Sequence[str], end: str) -> np.ndarray:
    world = np.array(rig.matrix_world)
    points = np.array([getattr(rig.pose.bones[name], end) for name in names], dtype=np.float64)
    return points @ world[:3, :3].T + world[:3, 3]


def observe(rig: bpy.types.Object, bones: HandBones, side: str, frames: Sequence[int]) -> HandPose:
    """``HandPose`` of ``rig``'s hand ``bones`` at each scene frame of ``frames`` (``frame_set``, then read)."""
    palms, fingers, tips, hands, arms = [], [], [], [], []
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        wrist, index, little = _world_points(rig, [bones.hand, bones.index, bones.little], "head")
        tail = _world_points(rig, [bones.hand], "tail")[0]
        along = (tail - wrist) / np.linalg.norm(tail - wrist)
        normal = np.cross(index - wrist, little - wrist) * (1.0 if side == "right" else -1.0)
        normal -= normal @ along * along
        normal /= np.linalg.norm(normal)
        palm = np.stack((along, normal, np.cross(along, normal)), axis=-1)
        vectors = _world_points(rig, bones.fingers, "tail") - _world_points(rig, bones.fingers, "head")
        palms.append(palm)
        fingers.append((vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)) @ palm)
        tips.append((_world_points(rig, bones.tips, "tail") - wrist) @ normal / np.linalg.norm(tail - wrist))
        pose_bone = rig.pose.bones[bones.hand]
        hands.append(np.array(pose_bone.matrix))
        parent = rig.pose.bones[bones.arm] if bones.arm else pose_bone.parent
        arm = rig.matrix_world @ parent.matrix if parent else rig.matrix_world
        arms.append(np.array(arm.to_quaternion().to_matrix()))
    return HandPose(*(np.array(values) for values in (palms, fingers, tips, hands, arms)))


def angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Degrees between unit vectors ``(..., 3)``."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


def turn_angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Degrees of the rotation between rotation matrices ``(..., 3, 3)``."""
    cosine = (np.trace(np.swapaxes(a, -1, -2) @ b, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


FIST = 0.3
"""Our fingertips this far (hand lengths) on the palm side, all four, make a fist."""


@dataclass(frozen=True)
class Seen:
    """The worst over the frames of what an animator compares between our hand and the target's.

    Attributes:
        fingers: degrees, a target finger bone's direction in its palm frame against ours.
        palm: degrees, the target palm's turn away from where the wrist mode puts it: its own palm before the bake
            (``fingers``), its first frame's palm in its arm's frame turned as ours turned since (``relative``), our
            palm's world orientation (``camera``).
        fist: the lowest target fingertip (``HandPose.tips``) on the frames our hand makes a fist; ``nan`` if none.
        fists: how many frames our hand makes a fist on.
    """

    fingers: float
    palm: float
    fist: float
    fists: int


def compare(ours: HandPose, before: HandPose, after: HandPose, wrist: str) -> Seen:
    """``Seen`` from our hand, the target's before the bake and the target's after it."""
    if wrist == "fingers":
        palm = turn_angles(before.palm, after.palm)
    elif wrist == "relative":
        in_arm = np.swapaxes(after.arm, -1, -2) @ after.palm
        wanted = in_arm[0] @ np.swapaxes(ours.palm[0], -1, -2) @ ours.palm
        palm = turn_angles(wanted, in_arm)
    else:
        palm = turn_angles(ours.palm, after.palm)
    fist = np.all(ours.tips > FIST, axis=-1)
    return Seen(
        float(angles(ours.fingers, after.fingers).max()),
        float(palm.max()),
        float(after.tips[fist].min()) if fist.any() else float("nan"),
        int(fist.sum()),
    )


def finger_error(source: bpy.types.Object, target: bpy.types.Object, pairs: Mapping[str, str], side: str,
                 frames: Sequence[int]) -> float:  # fmt: skip
    """Degrees: the worst angle over ``frames`` between a target finger bone's direction in its palm frame and our
    bone's in ours (``pairs``: ``{our bone: theirs}``, as for ``hand_bones``)."""
    ours = observe(source, hand_bones({name: name for name in pairs}, side), side, frames)
    theirs = observe(target, hand_bones(pairs, side), side, frames)
    return float(angles(ours.fingers, theirs.fingers).max())
