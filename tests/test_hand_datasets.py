import json
import os
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

from addon.core import kinematics, rotations
from addon.core.hand_model import default_hand_model
from addon.core.skeleton import FINGER_JOINT_KINDS, FINGERS, JOINT_INDEX, JOINT_NAMES
from addon.inference.placement import project
from training.data.hand_datasets import (
    RHD_TO_JOINT,
    FreiHandDataset,
    HandDatasetError,
    RhdDataset,
    crop_to_joints,
    load_rhd_annotations,
)

FREIHAND_SIZE = 224
RHD_SIZE = 320
WRIST_MARK = (255, 255, 255)


def hand_in_camera(seed: int) -> np.ndarray:
    """``(21, 3)`` default-hand rest joints facing the camera, slightly turned, 0.45 m away (metres, OpenCV axes)."""
    facing = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # fingers up, palm to the camera
    turn = rotations.to_matrix(rotations.from_axis_angle(np.random.default_rng(seed).normal(scale=0.3, size=3)))
    joints = default_hand_model().rest_joints() @ (turn @ facing).T
    return joints - joints.mean(axis=0) + [0.0, 0.0, 0.45]


def intrinsics(size: int) -> np.ndarray:
    """A pinhole K whose principal point is the image centre, ``(size − 1) / 2``."""
    return np.array([[230.0, 0.0, (size - 1) / 2], [0.0, 230.0, (size - 1) / 2], [0.0, 0.0, 1.0]])


def paint(uv: np.ndarray, size: int) -> np.ndarray:
    """``(size, size, 3)`` uint8 RGB: dark grey discs at the joints, a white one at the wrist, on black."""
    image = np.zeros((size, size, 3), dtype=np.uint8)
    for j, (u, v) in enumerate(np.round(uv).astype(int)):
        cv2.circle(image, (int(u), int(v)), 5, WRIST_MARK if j == 0 else (60, 60, 60), -1)
    return image


def write_freihand(root: Path, split: str, hands: list[np.ndarray], versions: int = 1) -> Path:
    """A FreiHAND layout: ``versions`` images of each hand (image ``i`` shows hand ``i mod len(hands)``)."""
    K = intrinsics(FREIHAND_SIZE)
    (root / split / "rgb").mkdir(parents=True)
    (root / f"{split}_xyz.json").write_text(json.dumps([hand.tolist() for hand in hands]))
    (root / f"{split}_K.json").write_text(json.dumps([K.tolist()] * len(hands)))
    for index in range(versions * len(hands)):
        image = paint(project(hands[index % len(hands)], K), FREIHAND_SIZE)
        assert cv2.imwrite(str(root / split / "rgb" / f"{index:08d}.jpg"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return root


RHD_NAMES = ["wrist"] + [f"{finger}_{kind}" for finger in FINGERS for kind in reversed(FINGER_JOINT_KINDS[finger])]
"""RHD's per-hand joint order as its README gives it: wrist, then per finger tip, DIP, PIP, MCP."""


def rhd_entry(xyz: np.ndarray, uv: np.ndarray, visible: np.ndarray, left: bool) -> dict[str, np.ndarray]:
    """One RHD annotation holding our-order joints as the ``left`` or right hand (the other hand all invisible)."""
    order = [JOINT_INDEX[name] for name in RHD_NAMES]
    hand = np.concatenate((uv[order], visible[order, None]), axis=1)
    absent = np.zeros((21, 3))
    return {
        "xyz": np.concatenate((xyz[order], np.zeros((21, 3))) if left else (np.zeros((21, 3)), xyz[order])),
        "uv_vis": np.concatenate((hand, absent) if left else (absent, hand)),
        "K": intrinsics(RHD_SIZE),
    }


def write_rhd(root: Path, split: str, entries: dict[int, tuple[dict[str, np.ndarray], np.ndarray]]) -> Path:
    """An RHD layout from ``{id: (annotation, RGB image)}``, the pickle at protocol 2 (as Python 2 wrote it)."""
    (root / split / "color").mkdir(parents=True)
    for image_id, (_, image) in entries.items():
        assert cv2.imwrite(str(root / split / "color" / f"{image_id:05d}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    annotations = {image_id: entry for image_id, (entry, _) in entries.items()}
    (root / split / f"anno_{split}.pickle").write_bytes(pickle.dumps(annotations, protocol=2))
    return root


def test_crop_is_the_1_3x_joint_box_mapped_to_128_pixels():
    uv = project(hand_in_camera(0), intrinsics(FREIHAND_SIZE))
    crop, crop_uv, _ = crop_to_joints(paint(uv, FREIHAND_SIZE), uv)
    assert crop.shape == (128, 128, 3) and crop.dtype == np.uint8
    extent = crop_uv.max(axis=0) - crop_uv.min(axis=0)
    assert extent.max() == pytest.approx(128 / 1.3)
    assert 0.5 * (crop_uv.max(axis=0) + crop_uv.min(axis=0)) == pytest.approx([63.5, 63.5])
    u, v = np.round(crop_uv[0]).astype(int)
    assert crop[v, u].min() > 200  # the wrist's white disc is where the crop's uv says


def test_freihand_samples_are_labelled_crops(tmp_path):
    hands = [hand_in_camera(seed) for seed in (1, 2)]
    dataset = FreiHandDataset(write_freihand(tmp_path, "training", hands, versions=2), split="training")
    assert len(dataset) == 4
    sample = dataset.sample(3, np.random.default_rng(0))  # the second version of hand 1
    assert {key: (value.shape, value.dtype) for key, value in sample.items()} == {
        "images": ((128, 128, 3), np.uint8),
        "uv": ((21, 2), np.float32),
        "xyz": ((21, 3), np.float32),
        "visible": ((21,), bool),
        "has_3d": ((), bool),
        "bone_m": ((), np.float32),
        "occluded": ((21,), bool),
    }
    np.testing.assert_allclose(sample["xyz"], kinematics.normalize_joints(hands[1]), atol=1e-6)
    assert sample["bone_m"] == pytest.approx(kinematics.reference_length(hands[1]), rel=1e-6)
    _, expected_uv, _ = crop_to_joints(np.zeros((224, 224, 3), np.uint8), project(hands[1], intrinsics(224)))
    np.testing.assert_allclose(sample["uv"], expected_uv, atol=1e-4)
    assert sample["visible"].all() and not sample["occluded"].any() and sample["has_3d"]
    u, v = np.round(sample["uv"][0]).astype(int)
    assert sample["images"][v, u].min() > 180  # JPEG keeps the white wrist disc near white


def test_freihand_missing_or_malformed_files_are_named(tmp_path):
    root = write_freihand(tmp_path, "evaluation", [hand_in_camera(0)])
    (root / "evaluation_K.json").write_text(json.dumps([[1.0, 2.0]]))
    with pytest.raises(HandDatasetError, match=r"evaluation_K\.json: holds an array of shape"):
        FreiHandDataset(root)
    (root / "evaluation_K.json").unlink()
    with pytest.raises(HandDatasetError, match=r"evaluation_K\.json: no such file"):
        FreiHandDataset(root)
    with pytest.raises(HandDatasetError, match=r"training_xyz\.json: no such file"):
        FreiHandDataset(root, split="training")


def test_freihand_evaluation_labels_must_match_their_images_and_lie_in_front(tmp_path):
    doubled = write_freihand(tmp_path / "doubled", "evaluation", [hand_in_camera(0)], versions=2)
    with pytest.raises(HandDatasetError, match="2 images for 1 evaluation annotations"):
        FreiHandDataset(doubled)
    for name, change in (("nan", lambda xyz: xyz * np.nan), ("behind", lambda xyz: xyz * [1.0, 1.0, -1.0])):
        root = write_freihand(tmp_path / name, "evaluation", [hand_in_camera(0)])
        (root / "evaluation_xyz.json").write_text(json.dumps([change(hand_in_camera(0)).tolist()]))
        with pytest.raises(HandDatasetError, match=r"evaluation_xyz\.json holds joints that are not finite"):
            FreiHandDataset(root)


def test_rhd_order_maps_to_ours():
    assert [RHD_NAMES[row] for row in RHD_TO_JOINT] == list(JOINT_NAMES)


def test_rhd_left_hand_is_mirrored_into_the_same_right_hand_crop(tmp_path):
    xyz = hand_in_camera(3)
    uv = project(xyz, intrinsics(RHD_SIZE))
    visible = np.ones(21)
    visible[JOINT_INDEX["index_tip"]] = 0
    # The left hand is the right one seen in a mirror: x → −x, and the image flipped (cx = (W − 1) / 2).
    mirrored_uv = uv * [-1.0, 1.0] + [RHD_SIZE - 1.0, 0.0]
    mirrored_xyz = xyz * [-1.0, 1.0, 1.0]
    image = paint(uv, RHD_SIZE)
    entries = {
        7: (rhd_entry(xyz, uv, visible, left=False), image),
        12: (rhd_entry(mirrored_xyz, mirrored_uv, visible, left=True), np.ascontiguousarray(image[:, ::-1])),
    }
    dataset = RhdDataset(write_rhd(tmp_path, "evaluation", entries))
    right, left = dataset.sample(0, np.random.default_rng(0)), dataset.sample(1, np.random.default_rng(0))
    np.testing.assert_allclose(right["xyz"], kinematics.normalize_joints(xyz), atol=1e-6)
    assert right["bone_m"] == pytest.approx(kinematics.reference_length(xyz), rel=1e-6)
    assert np.flatnonzero(right["occluded"]).tolist() == [JOINT_INDEX["index_tip"]]
    for key in ("xyz", "uv", "bone_m"):
        np.testing.assert_allclose(left[key], right[key], atol=1e-5, err_msg=key)
    assert np.abs(left["images"].astype(int) - right["images"]).max() <= 1  # fixed-point bilinear resampling
    np.testing.assert_array_equal(left["occluded"], right["occluded"])
    u, v = np.round(left["uv"][0]).astype(int)
    assert left["images"][v, u].min() > 250


class _Payload:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch '{self.marker}'",)


def test_rhd_pickle_with_code_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "anno_evaluation.pickle"
    path.write_bytes(pickle.dumps({0: {"xyz": _Payload(marker)}}, protocol=2))
    with pytest.raises(HandDatasetError, match=r"refusing to load global (posix|os)\.system"):
        load_rhd_annotations(path)
    assert not marker.exists()


@pytest.mark.parametrize("protocol", [2, 4])
def test_rhd_pickle_of_arrays_loads(tmp_path, protocol):
    entry = rhd_entry(hand_in_camera(0), np.arange(42.0).reshape(21, 2), np.ones(21), left=False)
    path = tmp_path / "anno.pickle"
    path.write_bytes(pickle.dumps({5: entry}, protocol=protocol))
    loaded = load_rhd_annotations(path)
    assert list(loaded) == [5]
    for key, value in entry.items():
        np.testing.assert_array_equal(loaded[5][key], value)


def test_malformed_rhd_annotations_are_named(tmp_path):
    path = tmp_path / "anno.pickle"
    path.write_bytes(pickle.dumps({0: {"xyz": np.zeros((21, 3)), "uv_vis": np.zeros((42, 3)), "K": np.eye(3)}}))
    with pytest.raises(HandDatasetError, match=r"anno\.pickle: entry 0 is not"):
        load_rhd_annotations(path)
    path.write_bytes(b"not a pickle")
    with pytest.raises(HandDatasetError, match=r"anno\.pickle: not a readable RHD annotation pickle"):
        load_rhd_annotations(path)
    with pytest.raises(HandDatasetError, match=r"missing\.pickle: no such file"):
        load_rhd_annotations(tmp_path / "missing.pickle")
    path.write_bytes(pickle.dumps({}, protocol=2))
    with pytest.raises(HandDatasetError, match=r"anno\.pickle: holds no annotation"):
        load_rhd_annotations(path)
    entry = rhd_entry(hand_in_camera(0), np.zeros((21, 2)), np.ones(21), left=False)
    path.write_bytes(pickle.dumps({"abc": entry}, protocol=2))
    with pytest.raises(HandDatasetError, match=r"anno\.pickle: key 'abc' is not an image id"):
        load_rhd_annotations(path)
