"""The transfer maths on synthetic rigs, measured from joint positions: our posed hand (the hand model, random
local turns) onto a target with an animated arm, an unmapped metacarpal, another rest shape (turned, scaled, fingers
curled) and random rolls. Fingers keep their directions and flexion axes in the palm frame, whatever the rolls; the
hand stays, turns as ours turned, or copies our world orientation, by wrist mode."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from addon.core import bone_space, palm, rotations
from addon.core.hand_model import default_hand_model
from addon.core.hand_transfer import TargetHand, clamp_angle, posed_rotations, transfer_rotations
from addon.core.retarget import RetargetError
from addon.core.skeleton import ARTICULATED_JOINTS, ARTICULATED_TAIL, JOINT_INDEX, JOINTS

FRAMES = 7
FINGER_JOINTS = list(ARTICULATED_JOINTS[1:])
THUMB = np.array([JOINTS[joint].finger == "thumb" for joint in FINGER_JOINTS])
INDEX, MIDDLE, LITTLE = (JOINT_INDEX[name] for name in ("index_mcp", "middle_mcp", "little_mcp"))


@dataclass
class Rig:
    """Bones with rest heads, tails and frames (armature space), parents first."""

    heads: np.ndarray
    tails: np.ndarray
    rest: np.ndarray
    parents: list[int]

    def positions(self, posed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(T, M, 3)`` posed heads and tails: Blender's evaluation with no pose locations."""
        heads = np.empty((len(posed), *self.heads.shape))
        tails = np.empty_like(heads)
        for bone, parent in enumerate(self.parents):
            if parent < 0:
                heads[:, bone] = self.heads[bone]
            else:
                carry = posed[:, parent] @ self.rest[parent].T
                heads[:, bone] = heads[:, parent] + carry @ (self.heads[bone] - self.heads[parent])
            tails[:, bone] = heads[:, bone] + posed[:, bone] @ self.rest[bone].T @ (self.tails[bone] - self.heads[bone])
        return heads, tails


def rolled_frames(directions: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``(N, 3, 3)`` frames with local Y along each direction and a random roll about it."""
    directions = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    y = np.broadcast_to([0.0, 1.0, 0.0], directions.shape)
    swing = rotations.from_two_vectors(y, directions)
    roll = rotations.from_axis_angle(y * rng.uniform(-np.pi, np.pi, (len(directions), 1)))
    return rotations.to_matrix(rotations.multiply(swing, roll))


def our_rig(hand: str) -> tuple[Rig, np.ndarray]:
    """Our 16 bones (``bone_space``'s rolls) and their rest joints."""
    joints = bone_space.to_armature(default_hand_model().rest_joints(np.zeros(10)))
    joints = joints * np.array([-1.0, 1.0, 1.0]) if hand == "left" else joints
    rest = bone_space.bone_rest_axes(joints, hand)
    rig = Rig(joints[list(ARTICULATED_JOINTS)], joints[ARTICULATED_TAIL], rest, list(bone_space.ARTICULATED_PARENT))
    return rig, joints


def their_rig(joints: np.ndarray, turn: np.ndarray, rolls: np.random.Generator) -> Rig:
    """An arm (bone 0), the hand (1), an unmapped index metacarpal (2), the 15 finger bones (3…, our order): the
    joints scaled 1.3×, each finger curled 15° at rest about its knuckle, turned by ``turn``, the hand's bones rolled
    at random by ``rolls``."""
    joints = joints * 1.3
    lateral = np.cross(joints[MIDDLE] - joints[0], joints[LITTLE] - joints[INDEX])
    curl = rotations.to_matrix(rotations.from_axis_angle(lateral / np.linalg.norm(lateral) * np.radians(15.0)))
    for finger in ("index", "middle", "ring", "little"):
        chain = [JOINT_INDEX[f"{finger}_{kind}"] for kind in ("mcp", "pip", "dip", "tip")]
        joints[chain[1:]] = (joints[chain[1:]] - joints[chain[0]]) @ curl.T + joints[chain[0]]
    joints = joints @ turn.T
    arm_head = joints[0] - 2.0 * (joints[MIDDLE] - joints[0])
    heads = np.vstack((arm_head, joints[0], joints[0], joints[FINGER_JOINTS]))
    tails = np.vstack((joints[0], joints[MIDDLE], joints[INDEX], joints[ARTICULATED_TAIL[1:]]))
    parents = [-1, 0, 1]
    for joint in FINGER_JOINTS:
        segment, finger = JOINTS[joint].segment, JOINTS[joint].finger
        parents.append(len(parents) - 1 if segment > 1 else 2 if finger == "index" else 1)
    rest = rolled_frames(tails - heads, rolls)
    rest[0] = rolled_frames(tails[:1] - heads[:1], np.random.default_rng(0))[0]  # the arm's roll stays
    return Rig(heads, tails, rest, parents)


def palm_of(heads: np.ndarray, tails: np.ndarray, hand_bone: int, knuckles: tuple[int, int], hand: str) -> np.ndarray:
    """``(..., 3, 3)`` the palm frame from (posed) positions ``(..., M, 3)``."""
    return palm.palm_frame(
        heads[..., hand_bone, :], tails[..., hand_bone, :], heads[..., knuckles[0], :], heads[..., knuckles[1], :], hand
    )


def in_palm(heads: np.ndarray, tails: np.ndarray, palm_frames: np.ndarray) -> np.ndarray:
    """``(T, N, 3)`` unit bone directions in the palm frame."""
    vectors = tails - heads
    return (vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)) @ palm_frames


OUR_KNUCKLES = (FINGER_JOINTS.index(INDEX) + 1, FINGER_JOINTS.index(LITTLE) + 1)
THEIR_KNUCKLES = (OUR_KNUCKLES[0] + 2, OUR_KNUCKLES[1] + 2)
FINGERS_OF_THEIRS = list(range(3, 18))


@dataclass
class Case:
    """Our posed hand (its palm frame and finger frames, what the transfer reads; its positions, what we measure)
    and a target rig with its evaluated arm and pose rotations."""

    hand: str
    theirs: Rig
    target: TargetHand
    source_palm: np.ndarray
    source_fingers: np.ndarray
    source_world: np.ndarray
    our_palm: np.ndarray
    our_directions: np.ndarray
    evaluated: np.ndarray
    basis: np.ndarray


def make_case(
    seed: int,
    hand: str = "right",
    turn: np.ndarray | None = None,
    roll_seed: int | None = None,
    posed_hand: bool = True,
) -> Case:
    """Our hand posed at random and a target (``their_rig``): its world rotation, its arm animated, its hand bone and
    metacarpal turned at random unless not ``posed_hand`` (a pose rotation means another turn under another roll)."""
    rng = np.random.default_rng(seed)
    ours, joints = our_rig(hand)
    turn = rotations.to_matrix(rotations.normalize(rng.normal(size=4))) if turn is None else turn
    theirs = their_rig(joints, turn, np.random.default_rng(seed if roll_seed is None else roll_seed))
    our_posed = posed_rotations(ours.rest, ours.parents, rotations.from_axis_angle(rng.normal(size=(FRAMES, 16, 3))))
    heads, tails = ours.positions(our_posed)
    our_palm = palm_of(heads, tails, 0, OUR_KNUCKLES, hand)
    rest_palm = palm_of(ours.heads, ours.tails, 0, OUR_KNUCKLES, hand)
    their_palm = palm_of(theirs.heads, theirs.tails, 1, THEIR_KNUCKLES, hand)
    target = TargetHand(
        rest=theirs.rest,
        heads=theirs.heads,
        parents=theirs.parents,
        world=rotations.to_matrix(rotations.normalize(rng.normal(size=4))),
        side=hand,
        palm=their_palm,
        wrist=theirs.heads[1],
        knuckles=THEIR_KNUCKLES,
        palm_bone=1,
        hand=1,
        fingers=FINGERS_OF_THEIRS,
        finger_frames=palm.anatomical_frames(theirs.heads[3:], theirs.tails[3:], their_palm, THUMB, hand),
    )
    basis = rotations.normalize(rng.normal(size=(1, 18, 4)))  # the metacarpal turned too: a palm cupped at random
    if not posed_hand:
        basis[:, 1:3] = rotations.identity_quat()
    before = np.repeat(basis, FRAMES, axis=0)
    before[:, 0] = rotations.normalize(rng.normal(size=(FRAMES, 4)))  # an animated arm
    return Case(
        hand, theirs, target,
        source_palm=palm.carried(our_posed[:, 0], ours.rest[0], rest_palm),
        source_fingers=palm.carried(
            our_posed[:, 1:], ours.rest[1:],
            palm.anatomical_frames(ours.heads[1:], ours.tails[1:], rest_palm, THUMB, hand),
        ),
        source_world=rotations.to_matrix(rotations.normalize(rng.normal(size=4))),
        our_palm=our_palm,
        our_directions=in_palm(heads[:, 1:], tails[:, 1:], our_palm),
        evaluated=posed_rotations(theirs.rest, theirs.parents, before),
        basis=basis,
    )  # fmt: skip


def bake(case: Case, wrist: str, limits: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The target with the transfer's keys, evaluated: its posed frames ``(T, 18, 3, 3)``, the palm frame measured
    from its joints ``(T, 3, 3)`` and its finger directions in that frame ``(T, 15, 3)``."""
    quats = transfer_rotations(
        case.source_palm, case.source_fingers, case.source_world, case.target, wrist, case.evaluated, case.basis,
        limits,
    )  # fmt: skip
    assert np.allclose(np.linalg.norm(quats, axis=-1), 1.0) and np.all(np.sum(quats[1:] * quats[:-1], axis=-1) >= 0)
    local = np.broadcast_to(case.basis, (FRAMES, 18, 4)).copy()
    local[:, 0] = rotations.from_matrix(case.theirs.rest[0].T @ case.evaluated[:, 0])
    local[:, [1] * (wrist != "fingers") + FINGERS_OF_THEIRS] = quats
    posed = posed_rotations(case.theirs.rest, case.theirs.parents, local)
    heads, tails = case.theirs.positions(posed)
    their_palm = palm_of(heads, tails, 1, THEIR_KNUCKLES, case.hand)
    return posed, their_palm, in_palm(heads[:, 3:], tails[:, 3:], their_palm)


def flexion_axes(frames: np.ndarray, palm_frames: np.ndarray) -> np.ndarray:
    """``(T, N, 3)`` the flexion axes (column 0) of ``(T, N, 3, 3)`` frames, in the palm frames ``(T, 3, 3)``."""
    return np.einsum("tnj,tjk->tnk", frames[..., 0], palm_frames)


@pytest.mark.parametrize(("seed", "hand"), [(0, "right"), (1, "right"), (2, "left")])
def test_fingers_keep_their_directions_and_flexion_axes_in_the_palm_and_the_hand_keeps_its_pose(seed, hand):
    case = make_case(seed, hand)
    posed, their_palm, directions = bake(case, "fingers")
    assert np.max(np.abs(directions - case.our_directions)) < 1e-9
    theirs = palm.carried(posed[:, 3:], case.theirs.rest[3:], case.target.finger_frames)
    assert np.max(np.abs(flexion_axes(theirs, their_palm) - flexion_axes(case.source_fingers, case.source_palm))) < 1e-6
    hand = case.evaluated[:, 0] @ case.theirs.rest[0].T @ case.theirs.rest[1] @ rotations.to_matrix(case.basis[0, 1])
    assert np.allclose(posed[:, 1], hand)


def test_the_rolls_change_the_keys_but_not_where_any_bone_goes():
    opposite = rotations.to_matrix(rotations.from_axis_angle(np.array([0.0, 0.0, np.pi])))  # rest hands opposite
    one, other = (make_case(3, turn=opposite, roll_seed=seed, posed_hand=False) for seed in (1, 2))
    assert np.max(np.abs(one.theirs.rest[1:] - other.theirs.rest[1:])) > 0.5
    for wrist in ("fingers", "relative", "camera"):
        keys = [transfer_rotations(case.source_palm, case.source_fingers, case.source_world, case.target, wrist,
                                   case.evaluated, case.basis) for case in (one, other)]  # fmt: skip
        assert np.max(np.abs(keys[0] - keys[1])) > 0.1
        heads, tails = zip(*(case.theirs.positions(bake(case, wrist)[0]) for case in (one, other)), strict=True)
        assert np.max(np.abs(heads[0] - heads[1])) < 1e-9 and np.max(np.abs(tails[0] - tails[1])) < 1e-9


@pytest.mark.parametrize("hand", ["right", "left"])
def test_wrist_relative_turns_the_palm_in_its_arms_frame_as_ours_turned_since_the_first_frame(hand):
    case = make_case(5, hand)
    posed, their_palm, directions = bake(case, "relative")
    in_arm = np.swapaxes(posed[:, 0], -1, -2) @ their_palm  # the palm seen from the (animated) arm
    ours = np.swapaxes(case.our_palm[0], -1, -2) @ case.our_palm
    theirs = np.swapaxes(in_arm[0], -1, -2) @ in_arm
    assert np.max(np.abs(ours - theirs)) < 1e-9 and np.max(np.abs(directions - case.our_directions)) < 1e-9
    first = posed[0, 0] @ case.theirs.rest[0].T @ case.theirs.rest[1] @ rotations.to_matrix(case.basis[0, 1])
    assert np.allclose(posed[0, 1], first)  # on the first frame the hand is where the target's own pose holds it


@pytest.mark.parametrize("hand", ["right", "left"])
def test_camera_space_copies_the_palms_world_orientation(hand):
    case = make_case(6, hand)
    _, their_palm, directions = bake(case, "camera")
    assert np.max(np.abs(case.target.world @ their_palm - case.source_world @ case.our_palm)) < 1e-9
    assert np.max(np.abs(directions - case.our_directions)) < 1e-9


def test_limits_cut_the_angle_and_the_bones_below_still_follow():
    case = make_case(7)
    limits = np.full(16, np.inf)
    limits[[0, 4]] = np.radians([10.0, 5.0])  # the hand, and index.01 (keyed after the hand and the thumb's three)
    quats = transfer_rotations(
        case.source_palm, case.source_fingers, case.source_world, case.target, "camera", case.evaluated, case.basis,
        limits,
    )  # fmt: skip
    angles = np.linalg.norm(rotations.to_axis_angle(quats), axis=-1)
    assert np.all(angles[:, 0] <= np.radians(10.0) + 1e-9) and np.all(angles[:, 4] <= np.radians(5.0) + 1e-9)
    assert np.any(np.isclose(angles[:, 0], np.radians(10.0)))
    _, _, directions = bake(case, "camera", limits)
    free = [bone for bone in range(15) if bone != 3]
    assert np.max(np.abs(directions[:, free] - case.our_directions[:, free])) < 1e-9  # in the palm, wherever it is
    assert np.max(np.abs(directions[:, 3] - case.our_directions[:, 3])) > 1e-3


def test_clamp_angle_keeps_the_axis():
    q = rotations.from_axis_angle(np.array([[0.0, 0.0, 2.0], [0.1, 0.0, 0.0]]))
    clamped = clamp_angle(q, np.array([1.0, 1.0]))
    assert np.allclose(rotations.to_axis_angle(clamped), [[0.0, 0.0, 1.0], [0.1, 0.0, 0.0]])


def test_an_unknown_wrist_mode_and_a_wrist_mode_without_a_hand_are_refused():
    case = make_case(8)
    args = (case.source_palm, case.source_fingers, case.source_world)
    with pytest.raises(RetargetError, match=r"wrist mode 'world'; expected one of fingers, relative, camera"):
        transfer_rotations(*args, case.target, "world", case.evaluated, case.basis)
    handless = TargetHand(**{**vars(case.target), "hand": -1})
    with pytest.raises(RetargetError, match=r"wrist mode 'relative' needs the target's hand bone"):
        transfer_rotations(*args, handless, "relative", case.evaluated, case.basis)
    assert transfer_rotations(*args, handless, "fingers", case.evaluated, case.basis).shape == (FRAMES, 15, 4)
