"""Roll-free palm and finger frames: our rig's rolls follow them, they move with the hand, a left hand mirrors a
right one, and a positive turn about a flexion axis curls into the palm."""

from __future__ import annotations

import numpy as np

from addon.core import bone_space, palm, rotations
from addon.core.hand_model import default_hand_model
from addon.core.skeleton import ARTICULATED_JOINTS, ARTICULATED_TAIL, JOINT_INDEX, JOINTS

FINGER_BONES = list(ARTICULATED_JOINTS[1:])
THUMB = np.array([JOINTS[joint].finger == "thumb" for joint in FINGER_BONES])


def rest_joints(hand: str) -> np.ndarray:
    joints = bone_space.to_armature(default_hand_model().rest_joints(np.zeros(10)))
    return joints * np.array([-1.0, 1.0, 1.0]) if hand == "left" else joints


def frames_of(joints: np.ndarray, hand: str) -> tuple[np.ndarray, np.ndarray]:
    """The palm frame and the 15 finger bones' anatomical frames of a set of joints."""
    knuckles = joints[JOINT_INDEX["index_mcp"]], joints[JOINT_INDEX["little_mcp"]]
    palm_frame = palm.palm_frame(joints[0], joints[JOINT_INDEX["middle_mcp"]], *knuckles, hand)
    tails = joints[ARTICULATED_TAIL[1:]]
    return palm_frame, palm.anatomical_frames(joints[FINGER_BONES], tails, palm_frame, THUMB, hand)


def angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Degrees of the rotation between frames ``a`` and ``b``."""
    return np.degrees(
        np.linalg.norm(rotations.to_axis_angle(rotations.from_matrix(np.swapaxes(a, -1, -2) @ b)), axis=-1)
    )


def test_our_rigs_bone_axes_are_the_anatomical_frames_on_both_sides():
    for hand in ("right", "left"):
        joints = rest_joints(hand)
        palm_frame, frames = frames_of(joints, hand)
        assert np.allclose(np.linalg.det(frames), 1.0) and np.allclose(np.linalg.det(palm_frame), 1.0)
        assert np.max(angles(frames, bone_space.bone_rest_axes(joints, hand)[1:])) < 1.0
        # The palm normal faces away from the back of the hand.
        assert palm_frame[:, 1] @ bone_space.dorsal_normal(joints, hand) < -0.99


def test_frames_turn_with_the_hand_and_a_left_hand_mirrors_a_right_one():
    rng = np.random.default_rng(0)
    joints = rest_joints("right")
    palm_frame, frames = frames_of(joints, "right")
    turn = rotations.to_matrix(rotations.normalize(rng.normal(size=4)))
    moved = joints @ turn.T * 0.01 + rng.normal(size=3)
    moved_palm, moved_frames = frames_of(moved, "right")
    assert np.allclose(moved_palm, turn @ palm_frame) and np.allclose(moved_frames, turn @ frames)
    mirror = np.diag([-1.0, 1.0, 1.0])
    left_palm, left_frames = frames_of(joints @ mirror, "left")
    # Directions and normals mirror as vectors; flexion axes flip (Blender's mirrored X), as our left rig's do.
    assert np.allclose(left_palm[:, :2], mirror @ palm_frame[:, :2])
    assert np.allclose(left_frames[..., 1:], mirror @ frames[..., 1:])
    assert np.allclose(left_frames[..., 0], -(frames[..., 0] @ mirror))


def test_a_positive_turn_about_the_flexion_axis_curls_into_the_palm_even_for_bones_curled_at_rest():
    joints = rest_joints("right")
    palm_frame, _ = frames_of(joints, "right")
    heads = np.zeros((3, 3))
    tails = np.stack((palm_frame[:, 0], palm_frame[:, 0] + 20.0 * palm_frame[:, 1], palm_frame[:, 1]))  # 0°, 87°, 90°
    frames = palm.anatomical_frames(heads, tails, palm_frame, np.zeros(3, dtype=bool), "right")
    assert np.allclose(np.linalg.det(frames), 1.0)
    assert np.allclose(frames[:, :, 0], palm_frame[:, 2], atol=1e-12)  # the palm's lateral axis for all three
    # The bone's z = x × y is where a positive turn takes it: into the palm, then on towards the wrist.
    assert np.allclose(frames[0, :, 2], palm_frame[:, 1]) and np.allclose(frames[2, :, 2], -palm_frame[:, 0])
    curled = rotations.rotate(rotations.from_axis_angle(frames[0, :, 0] * 0.2), frames[0, :, 1])
    assert curled @ palm_frame[:, 1] > 0.19


def test_a_carried_frame_rides_on_its_bone():
    rng = np.random.default_rng(1)
    rest, frame, turn = rotations.to_matrix(rotations.normalize(rng.normal(size=(3, 4))))
    assert np.allclose(palm.carried(rest, rest, frame), frame)
    assert np.allclose(palm.carried(turn @ rest, rest, frame), turn @ frame)
