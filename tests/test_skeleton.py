import numpy as np

from addon.core import skeleton

# minimal-hand (CalciferZh/minimal-hand, kinematics.py) labels its MANO-order joints like this;
# typed here as the independent reference the derived map must agree with.
MINIMAL_HAND_MANO_LABELS = (
    "W", "I0", "I1", "I2", "M0", "M1", "M2", "L0", "L1", "L2",
    "R0", "R1", "R2", "T0", "T1", "T2", "I3", "M3", "L3", "R3", "T3",
)  # fmt: skip
MINIMAL_HAND_MANO_PARENTS = (None, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14, 3, 6, 9, 12, 15)


def test_design_order_and_parents():
    assert skeleton.NUM_JOINTS == 21
    assert skeleton.JOINT_NAMES[:5] == ("wrist", "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip")
    assert skeleton.JOINT_NAMES[9] == "middle_mcp" and skeleton.JOINT_NAMES[20] == "little_tip"
    assert skeleton.PARENTS.tolist() == [-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19]
    assert all(parent < child for child, parent in enumerate(skeleton.PARENTS))
    assert skeleton.ROOT_JOINT == 9 and skeleton.REFERENCE_BONE == (0, 9)
    assert skeleton.TIP_JOINTS == (4, 8, 12, 16, 20)
    assert len(skeleton.ARTICULATED_JOINTS) == 16 and not set(skeleton.TIP_JOINTS) & set(skeleton.ARTICULATED_JOINTS)
    assert skeleton.PALM_BONES == (1, 5, 9, 13, 17)


def test_mano_order_matches_minimal_hand_labels_and_parents():
    assert skeleton.MANO_LABELS == MINIMAL_HAND_MANO_LABELS
    ours_in_mano = skeleton.MANO_TO_JOINT
    for mano_index, mano_parent in enumerate(MINIMAL_HAND_MANO_PARENTS):
        expected = -1 if mano_parent is None else ours_in_mano[mano_parent]
        assert skeleton.PARENTS[ours_in_mano[mano_index]] == expected


def test_mano_maps_are_inverse():
    values = np.arange(21) * 10
    assert np.array_equal(values[skeleton.MANO_TO_JOINT][skeleton.JOINT_TO_MANO], values)
    assert skeleton.MANO_ARTICULATED_TO_JOINT.tolist() == [0, 5, 6, 7, 9, 10, 11, 17, 18, 19, 13, 14, 15, 1, 2, 3]


def test_mpii_is_design_order():
    assert skeleton.MPII_LABELS[:6] == ("W", "T0", "T1", "T2", "T3", "I0")
    assert np.array_equal(skeleton.MPII_TO_JOINT, np.arange(21))


def test_unknown_label_is_named():
    try:
        skeleton.order_from_labels(["W", "X9"])
    except ValueError as error:
        assert "X9" in str(error)
    else:
        raise AssertionError("unknown label accepted")


def test_blender_bone_names_mirror_and_are_unique():
    right = skeleton.blender_bone_names("right")
    left = skeleton.blender_bone_names("left")
    assert len(set(right)) == 16
    assert right[0] == "hand.R" and right[1] == "thumb.01.R" and right[4] == "index.01.R" and right[-1] == "little.03.R"
    assert [name.replace(".R", ".L") for name in right] == list(left)


def test_articulated_tails_and_rotations():
    # The bone starting at each articulated joint ends at that joint's child (wrist: middle MCP).
    for joint, tail in zip(skeleton.ARTICULATED_JOINTS, skeleton.ARTICULATED_TAIL, strict=True):
        assert skeleton.PARENTS[tail] == joint
    assert skeleton.ARTICULATED_ROTATION[0] == 0
    assert np.array_equal(skeleton.ARTICULATED_ROTATION[1:], skeleton.ARTICULATED_TAIL[1:])
