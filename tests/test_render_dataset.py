"""Rendered-shard datasets: crops and labels move together, 3D labels turn with the image, shards, backgrounds."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from addon.core import kinematics, rotations
from addon.core.crop_framing import CropFraming
from addon.core.hand_model import default_hand_model
from addon.core.skeleton import NUM_JOINTS, PARENTS, REFERENCE_BONE, ROOT_JOINT
from training.data.augment import UPRIGHT_AUGMENT, AugmentConfig, colour_transform
from training.data.backgrounds import (
    BACKGROUND_LICENCES,
    TEST_BACKGROUNDS,
    TRAIN_BACKGROUNDS,
    BackgroundPool,
    procedural_background,
)
from training.data.render_dataset import RenderedHandDataset
from training.losses.detnet_losses import detnet_losses, heatmap_loss, heatmap_targets
from training.models.detnet import DetNet, DetNetConfig
from training.runs.loop import load_checkpoint
from training.train_detnet import main

SIZE = 120
"""Side of the fake renders: not the crop size, so the dataset must read it from the images."""
JOINT_COLOURS = cv2.cvtColor(
    np.stack(
        [np.arange(NUM_JOINTS) * 180 // NUM_JOINTS, np.full(NUM_JOINTS, 255), np.full(NUM_JOINTS, 255)], axis=1
    ).astype(np.uint8)[None],
    cv2.COLOR_HSV2RGB,
)[0].astype(int)
"""A distinct saturated RGB colour per joint, painted as an opaque disc at the joint."""
GEOMETRY_ONLY = AugmentConfig(
    rotation_probability=1.0,
    jitter_probability=1.0,
    occluder_probability=0.0,
    colour_probability=0.0,
    blur_probability=0.0,
    noise_probability=0.0,
    jpeg_probability=0.0,
)
ROTATION_ONLY = AugmentConfig(**{**GEOMETRY_ONLY.__dict__, "jitter_probability": 0.0})
HIDDEN_JOINT = 4
"""Joint marked hidden (self-occluded) in every fake label."""


def fake_hand(k: int, depth: float) -> np.ndarray:
    """``(21, 3)`` camera-space joints (metres) of the flat default hand facing the camera, turned by 40° · k in the
    image plane, tilted, centred on the optical axis at ``depth``."""
    facing = rotations.from_matrix(np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    tilt = rotations.from_axis_angle(np.array([0.3, 0.0, 0.0]))
    turn = rotations.from_axis_angle(np.array([0.0, 0.0, np.radians(40.0 * k)]))
    quat = np.broadcast_to(rotations.multiply(turn, rotations.multiply(tilt, facing)), (NUM_JOINTS, 4))
    joints = kinematics.forward_kinematics(quat, default_hand_model().rest_joints())
    return joints - 0.5 * (joints.min(axis=0) + joints.max(axis=0)) + np.array([0.0, 0.0, depth])


def write_shard(folder: Path, count: int = 4, orthographic: bool = False, labels: bool = True) -> dict:
    """A shard as ``training.render.render_data`` writes it: transparent RGBA renders with a coloured disc at every
    joint, and (``labels``) its ``labels.npz``. ``orthographic``: a far camera with a long lens, nearly affine."""
    depth, focal = (450.0, 200000.0) if orthographic else (0.45, 200.0)
    intrinsics = np.array([[focal, 0.0, (SIZE - 1) / 2], [0.0, focal, (SIZE - 1) / 2], [0.0, 0.0, 1.0]])
    xyz = np.stack([fake_hand(k, depth) for k in range(count)])
    projected = xyz @ intrinsics.T
    uv = projected[..., :2] / projected[..., 2:]
    folder.mkdir(parents=True)
    for k in range(count):
        image = np.zeros((SIZE, SIZE, 4), np.uint8)
        for joint in range(NUM_JOINTS):
            colour = (*JOINT_COLOURS[joint][::-1].tolist(), 255)  # BGRA for cv2
            centre = tuple(int(c) for c in np.round(uv[k, joint] * 16))
            cv2.circle(image, centre, 2 * 16, colour, -1, cv2.LINE_8, 4)
        cv2.imwrite(str(folder / f"{k:05d}.png"), image)
    visible = np.ones((count, NUM_JOINTS), bool)
    visible[:, HIDDEN_JOINT] = False
    fields = {
        "index": np.arange(count),
        "uv": uv,
        "xyz": xyz,
        "visible": visible,
        "beta": np.zeros((count, 10)),
        "quat_global": np.tile([1.0, 0.0, 0.0, 0.0], (count, NUM_JOINTS, 1)),
        "intrinsics": np.broadcast_to(intrinsics, (count, 3, 3)),
        "tone": np.full(count, 0.5),
    }
    if labels:
        np.savez(folder / "labels.npz", **fields)
    return fields


@pytest.fixture(scope="module")
def backgrounds(tmp_path_factory) -> Path:
    """A background folder with two licensed names: a red photo and a grey one."""
    folder = tmp_path_factory.mktemp("backgrounds")
    red = np.zeros((200, 300, 3), np.uint8)
    red[..., 2] = 200
    cv2.imwrite(str(folder / "astronaut.png"), red)
    cv2.imwrite(str(folder / "camera.png"), np.full((256, 256), 90, np.uint8))
    cv2.imwrite(str(folder / "unlicensed.png"), red)
    return folder


@pytest.fixture(scope="module")
def renders(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("renders")
    write_shard(folder / "shard_00000")
    return folder


@pytest.fixture(scope="module")
def pool(backgrounds) -> BackgroundPool:
    return BackgroundPool.from_folder(backgrounds)


def test_evaluation_crop_is_the_exact_joint_box(renders, pool):
    dataset = RenderedHandDataset([renders], pool, augment=None)
    assert len(dataset) == 4
    for index in range(4):
        sample = dataset.sample(index, np.random.default_rng(index))
        uv = sample["uv"].astype(np.float64)
        low, high = uv.min(axis=0), uv.max(axis=0)
        assert np.all(low >= 0.0) and np.all(high <= 127.0) and sample["visible"].all()
        assert (high - low).max() == pytest.approx(128 / 1.3, abs=1e-3)
        np.testing.assert_allclose(0.5 * (low + high), 63.5, atol=1e-3)
        again = dataset.sample(index, np.random.default_rng(index))
        assert all(np.array_equal(sample[key], again[key]) for key in sample)


@pytest.mark.parametrize("augment", [None, GEOMETRY_ONLY], ids=["evaluation", "rotated-and-jittered"])
def test_labels_land_on_the_painted_joints(renders, pool, augment):
    dataset = RenderedHandDataset([renders], pool, augment=augment)
    checked = 0
    for seed in range(12):
        sample = dataset.sample(seed % len(dataset), np.random.default_rng(seed))
        pixel = np.round(sample["uv"]).astype(int)
        for joint in np.flatnonzero(sample["visible"] & (pixel >= 0).all(-1) & (pixel <= 127).all(-1)):
            u, v = pixel[joint]
            np.testing.assert_allclose(sample["images"][v, u], JOINT_COLOURS[joint], atol=3, err_msg=f"joint {joint}")
            checked += 1
    assert checked > 0.8 * 12 * NUM_JOINTS


def test_xyz_is_normalised_and_bone_length_is_metres(renders, pool):
    labels = np.load(renders / "shard_00000" / "labels.npz")
    dataset = RenderedHandDataset([renders], pool, augment=None)
    sample = dataset.sample(2, np.random.default_rng(0))
    xyz = sample["xyz"].astype(np.float64)
    np.testing.assert_allclose(xyz[ROOT_JOINT], 0.0, atol=1e-6)
    assert np.linalg.norm(xyz[REFERENCE_BONE[0]]) == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_allclose(xyz, kinematics.normalize_joints(labels["xyz"][2]), atol=1e-6)
    assert sample["bone_m"] == pytest.approx(kinematics.reference_length(labels["xyz"][2]), rel=1e-6)
    assert sample["bone_m"] == pytest.approx(0.1062, abs=1e-3)  # the default hand's wrist → middle MCP
    assert sample["occluded"].tolist() == [joint == HIDDEN_JOINT for joint in range(NUM_JOINTS)]


def test_turned_crop_keeps_3d_consistent_with_2d_near_orthographic(tmp_path, pool):
    write_shard(tmp_path / "shard_00000", orthographic=True)
    dataset = RenderedHandDataset([tmp_path], pool, augment=ROTATION_ONLY)
    for seed in range(6):
        sample = dataset.sample(seed % 4, np.random.default_rng(seed))
        uv, xy = sample["uv"].astype(np.float64), sample["xyz"][:, :2].astype(np.float64)
        # With an affine camera, crop pixels are a positive scale of the turned xy plus a shift, with no rotation.
        design = np.concatenate((xy.reshape(-1, 1), np.tile(np.eye(2), (NUM_JOINTS, 1))), axis=1)
        (scale, *_), residual, *_ = np.linalg.lstsq(design, uv.reshape(-1), rcond=None)
        assert scale > 0.0 and np.sqrt(residual[0] / NUM_JOINTS) < 0.05
        bones_2d = uv - uv[np.maximum(PARENTS, 0)]
        bones_xy = xy - xy[np.maximum(PARENTS, 0)]
        cosine = (bones_2d * bones_xy).sum(-1)[1:] / np.linalg.norm(bones_2d[1:], axis=-1)
        np.testing.assert_allclose(cosine / np.linalg.norm(bones_xy[1:], axis=-1), 1.0, atol=1e-4)


def test_turned_xyz_projects_onto_the_turned_crop_in_perspective(renders, pool):
    labels = np.load(renders / "shard_00000" / "labels.npz")
    dataset = RenderedHandDataset([renders], pool, augment=ROTATION_ONLY)
    angles = []
    for seed in range(6):
        index = seed % 4
        sample = dataset.sample(index, np.random.default_rng(seed))
        before, after = kinematics.normalize_joints(labels["xyz"][index]), sample["xyz"].astype(np.float64)
        np.testing.assert_allclose(after[:, 2], before[:, 2], atol=1e-6)  # turned about the optical axis
        sine = (before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]).sum()
        angle = np.arctan2(sine, (before[:, :2] * after[:, :2]).sum())
        angles.append(angle)
        turn = np.array([[np.cos(angle), -np.sin(angle), 0.0], [np.sin(angle), np.cos(angle), 0.0], [0, 0, 1]])
        np.testing.assert_allclose(before @ turn.T, after, atol=1e-5)
        # The camera-space hand turned the same way, projected by K, is the crop up to a scale and a shift.
        projected = labels["xyz"][index] @ turn.T @ labels["intrinsics"][index].T
        image = projected[:, :2] / projected[:, 2:]
        design = np.concatenate((image.reshape(-1, 1), np.tile(np.eye(2), (NUM_JOINTS, 1))), axis=1)
        (scale, *_), residual, *_ = np.linalg.lstsq(design, sample["uv"].astype(np.float64).reshape(-1), rcond=None)
        assert scale > 0.0 and np.sqrt(residual[0] / NUM_JOINTS) < 1e-3
    assert np.ptp(angles) > 1.0  # the crops really were turned, by different angles


def test_batches_follow_the_detnet_format_and_the_generator(renders, pool):
    dataset = RenderedHandDataset([renders], pool, fraction_2d_only=0.5)
    batch = dataset.batch(np.random.default_rng(5), 6)
    expected = {
        "images": ((6, 128, 128, 3), torch.uint8),
        "uv": ((6, NUM_JOINTS, 2), torch.float32),
        "xyz": ((6, NUM_JOINTS, 3), torch.float32),
        "visible": ((6, NUM_JOINTS), torch.bool),
        "has_3d": ((6,), torch.bool),
        "bone_m": ((6,), torch.float32),
        "occluded": ((6, NUM_JOINTS), torch.bool),
    }
    assert {key: (tuple(value.shape), value.dtype) for key, value in batch.items()} == expected
    again = dataset.batch(np.random.default_rng(5), 6)
    assert all(torch.equal(batch[key], again[key]) for key in batch)
    other = dataset.batch(np.random.default_rng(6), 6)
    assert not torch.equal(batch["images"], other["images"])
    assert not batch["xyz"][~batch["has_3d"]].any()
    assert torch.equal(batch["visible"], ((batch["uv"] >= -0.5) & (batch["uv"] <= 127.5)).all(-1))


def test_negative_samples_are_bare_backgrounds_that_train_only_the_heatmaps(renders, pool):
    plain = RenderedHandDataset([renders], pool, augment=None, negative_fraction=1.0)
    generator = np.random.default_rng(3)
    bare = plain.background_sample(generator)["images"]
    np.testing.assert_array_equal(bare, pool.crop(np.random.default_rng(3), 128))  # nothing drawn over it
    dataset = RenderedHandDataset([renders], pool, negative_fraction=1.0)
    batch = dataset.batch(np.random.default_rng(4), 3)
    assert not batch["visible"].any() and not batch["has_3d"].any() and not batch["occluded"].any()
    assert torch.equal(batch["visible"], ((batch["uv"] >= -0.5) & (batch["uv"] <= 127.5)).all(-1))
    assert not heatmap_targets(batch["uv"], batch["visible"]).any()
    torch.manual_seed(0)
    maps = DetNet(DetNetConfig("lite"))(batch["images"])
    terms = detnet_losses(maps, batch)
    expected_heatmap = heatmap_loss(torch.zeros_like(maps.heatmaps, dtype=torch.float32), maps.heatmaps, False)
    assert torch.allclose(terms["heatmap"], expected_heatmap) and terms["location"] == terms["delta"] == 0.0
    mixed = RenderedHandDataset([renders], pool, negative_fraction=0.5).batch(np.random.default_rng(5), 64)
    without_hand = int((~mixed["visible"].any(dim=1)).sum())
    assert 16 <= without_hand <= 48  # with a hand, the jittered crop always keeps some joints inside


def test_occluders_cover_joints_and_are_reported(renders, pool):
    config = AugmentConfig(**{**GEOMETRY_ONLY.__dict__, "occluder_probability": 1.0})
    dataset = RenderedHandDataset([renders], pool, augment=config)
    shown, covered = [], []
    for seed in range(10):
        sample = dataset.sample(seed % 4, np.random.default_rng(seed))
        pixel = np.clip(np.round(sample["uv"]).astype(int), 0, 127)
        colours = sample["images"][pixel[:, 1], pixel[:, 0]].astype(int)
        painted = np.abs(colours - JOINT_COLOURS).max(axis=-1) <= 3
        under = sample["occluded"].copy()
        under[HIDDEN_JOINT] = False  # hidden in the render's label, drawn on in the fake
        shown += painted[sample["visible"] & ~under].tolist()
        covered += painted[sample["visible"] & under].tolist()
    # Joints under an occluder lose their colour; the others keep it (but where an anti-aliased edge grazes them).
    assert len(covered) > 10 and np.mean(covered) < 0.1 and np.mean(shown) > 0.95


def test_photometric_jitter_of_zero_range_is_identity():
    image = np.random.default_rng(0).uniform(0, 255, (8, 8, 3)).astype(np.float32)
    still = AugmentConfig(brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0)
    matrix, offset = colour_transform(image, np.random.default_rng(0), still)
    np.testing.assert_allclose(matrix, np.eye(3), atol=1e-6)
    np.testing.assert_allclose(offset, 0.0, atol=1e-4)
    hue_only = AugmentConfig(brightness=0.0, contrast=0.0, saturation=0.0, hue=0.5)
    matrix, _ = colour_transform(image, np.random.default_rng(1), hue_only)
    np.testing.assert_allclose(matrix @ np.ones(3), np.ones(3), atol=1e-6)  # grey stays grey
    assert not np.allclose(matrix, np.eye(3), atol=1e-2)


def test_incomplete_shards_are_skipped_until_their_labels_appear(tmp_path, pool):
    write_shard(tmp_path / "shard_00000")
    fields = write_shard(tmp_path / "shard_00001", count=3, labels=False)
    dataset = RenderedHandDataset([tmp_path], pool)
    assert len(dataset) == 4 and dataset.refresh() == 0
    np.savez(tmp_path / "shard_00001" / "labels.npz", **fields)
    assert dataset.refresh() == 3 and len(dataset) == 7
    assert dataset.sample(6, np.random.default_rng(0))["images"].shape == (128, 128, 3)
    assert dataset.description()["images"] == 4  # as built: a resumed run keeps its first description


def test_labels_are_the_raw_rows_of_each_images_shard(tmp_path, pool):
    first = write_shard(tmp_path / "shard_00000", count=2)
    second = write_shard(tmp_path / "shard_00001", count=3)
    second["beta"] = np.arange(30.0).reshape(3, 10)
    np.savez(tmp_path / "shard_00001" / "labels.npz", **second)
    dataset = RenderedHandDataset([tmp_path], pool, augment=None)
    for index, (fields, k) in enumerate([(first, 0), (first, 1), (second, 0), (second, 1), (second, 2)]):
        labels = dataset.labels(index)
        assert set(labels) == set(fields)
        for name, values in fields.items():
            np.testing.assert_array_equal(labels[name], values[k], err_msg=name)
        sample = dataset.sample(index, np.random.default_rng(index))
        np.testing.assert_allclose(sample["xyz"], kinematics.normalize_joints(labels["xyz"]), atol=1e-6)
    with pytest.raises(IndexError, match="image 5 of 5"):
        dataset.labels(5)


def test_missing_or_empty_data_folders_are_named(tmp_path, pool):
    missing = tmp_path / "no_renders"
    with pytest.raises(FileNotFoundError, match="no_renders"):
        RenderedHandDataset([missing], pool)
    (tmp_path / "empty" / "shard_00000").mkdir(parents=True)
    with pytest.raises(ValueError, match="empty: no complete shard"):
        RenderedHandDataset([tmp_path / "empty"], pool)


def test_background_pool_uses_only_licensed_files(backgrounds, pool):
    assert pool.names() == ["astronaut.png", "camera.png"]
    assert pool.licences() == {name: BACKGROUND_LICENCES[name] for name in pool.names()}
    with pytest.raises(ValueError, match=r"unlicensed\.png"):
        BackgroundPool.from_folder(backgrounds, ["unlicensed.png"])
    with pytest.raises(FileNotFoundError, match=r"coffee\.png"):
        BackgroundPool.from_folder(backgrounds, ["coffee.png"])
    red_only = BackgroundPool.from_folder(backgrounds, ["astronaut.png"])
    crops = [red_only.crop(np.random.default_rng(seed), 64) for seed in range(40)]
    assert all(crop.shape == (64, 64, 3) and crop.dtype == np.uint8 for crop in crops)
    red = [bool((crop == [200, 0, 0]).all()) for crop in crops]
    assert 0.6 < np.mean(red) < 1.0  # photos, and now and then a procedural fill
    assert np.array_equal(red_only.crop(np.random.default_rng(3), 64), crops[3])


def test_grey_photos_are_tinted_and_procedural_fills_vary(backgrounds):
    grey = BackgroundPool.from_folder(backgrounds, ["camera.png"])
    grey.procedural_fraction = 0.0
    crop = grey.crop(np.random.default_rng(0), 32).astype(int)
    assert len(np.unique(crop.reshape(-1, 3), axis=0)) == 1 and len(set(crop[0, 0])) == 3
    fills = [procedural_background(np.random.default_rng(seed), 32) for seed in range(12)]
    assert len({fill.tobytes() for fill in fills}) == 12 and np.std([fill.mean() for fill in fills]) > 10


def test_the_test_backgrounds_are_held_out():
    assert set(TRAIN_BACKGROUNDS).isdisjoint(TEST_BACKGROUNDS)
    assert set(TRAIN_BACKGROUNDS) | set(TEST_BACKGROUNDS) == set(BACKGROUND_LICENCES)
    assert "coffee.png" in TEST_BACKGROUNDS  # the shipped sample clip's background stays unseen


def studio_light(name: str) -> Path | None:
    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        return None
    return next(Path(spec.origin).parent.glob(f"*/datafiles/studiolights/world/{name}"), None)


def test_studio_light_hdri_is_tone_mapped(tmp_path):
    source = studio_light("studio.exr")
    if source is None:
        pytest.skip("no bpy wheel with studio lights")
    shutil.copy(source, tmp_path / "studio.exr")
    pool = BackgroundPool.from_folder(tmp_path)
    pool.procedural_fraction = 0.0
    crop = pool.crop(np.random.default_rng(0), 64)
    assert pool.names() == ["studio.exr"] and crop.shape == (64, 64, 3)
    assert 20 < crop.mean() < 235


def test_cli_trains_on_rendered_data(tmp_path, renders, backgrounds, one_thread):
    run = tmp_path / "run"
    data_arguments = ["--data", "rendered", "--data-dir", str(renders), "--backgrounds", str(backgrounds)]
    loop_arguments = ["--steps", "2", "--batch-size", "2", "--warmup-steps", "1", "--log-every", "1"]
    main(["--run-dir", str(run), *data_arguments, *loop_arguments, "--negative-fraction", "0.25", "--no-progress"])
    data = load_checkpoint(run / "checkpoint.pt")["data"]
    assert data["dataset"] == "rendered" and data["images"] == 4 and data["negative_fraction"] == 0.25
    assert list(data["backgrounds"]) == ["astronaut.png", "camera.png"]  # the training ones; unlicensed.png is not
    assert data["dirs"][0]["path"] == str(renders)


def test_loader_workers_train_on_rendered_data_as_the_training_process_does(tmp_path, renders, backgrounds, one_thread):
    data_arguments = ["--data", "rendered", "--data-dir", str(renders), "--backgrounds", str(backgrounds)]
    loop_arguments = ["--steps", "2", "--batch-size", "2", "--warmup-steps", "1", "--negative-fraction", "0.25"]
    for workers in (0, 2):
        run = ["--run-dir", str(tmp_path / f"workers{workers}"), "--loader-workers", str(workers), "--no-progress"]
        main([*run, *data_arguments, *loop_arguments])
    alone, with_workers = (load_checkpoint(tmp_path / f"workers{n}" / "checkpoint.pt")["model"] for n in (0, 2))
    assert all(torch.equal(alone[name], with_workers[name]) for name in alone)


def test_cli_names_a_missing_data_folder(tmp_path, backgrounds, capsys):
    missing = tmp_path / "nowhere"
    with pytest.raises(SystemExit):
        main(
            [
                "--run-dir",
                str(tmp_path / "run"),
                "--data",
                "rendered",
                "--data-dir",
                str(missing),
                "--backgrounds",
                str(backgrounds),
            ]
        )
    assert f"{missing}: no such rendered-data folder" in capsys.readouterr().err


def test_cli_refuses_to_train_on_the_held_out_split(tmp_path, renders, backgrounds, capsys):
    held_out = tmp_path / "test_split"
    shutil.copytree(renders, held_out)
    (held_out / "manifest.json").write_text('{"seed": 1, "split": "test", "shards": []}')
    arguments = ["--data", "rendered", "--data-dir", str(renders), str(held_out), "--backgrounds", str(backgrounds)]
    with pytest.raises(SystemExit):
        main(["--run-dir", str(tmp_path / "run"), *arguments, "--steps", "1", "--no-progress"])
    assert f"{held_out}: renders of the held-out test split" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_upright_framing_turns_every_hand_wrist_down_at_the_models_size(renders, pool):
    framing = CropFraming(size=224, box_scale=1.6, upright=True)
    dataset = RenderedHandDataset([renders], pool, augment=None, framing=framing)
    wrist, middle_mcp = REFERENCE_BONE
    for index in range(4):  # the fake hands are turned by 0°, 40°, 80° and 120°
        sample = dataset.sample(index, np.random.default_rng(index))
        assert sample["images"].shape == (224, 224, 3)
        up = sample["uv"][middle_mcp] - sample["uv"][wrist]
        assert up[1] < 0 and abs(up[0]) < 1e-3 * abs(up[1])
        # The 3D label turned with the crop: its bone, seen from the camera, points the same way.
        bone = sample["xyz"][middle_mcp, :2] - sample["xyz"][wrist, :2]
        assert bone[1] < 0 and abs(np.arctan2(bone[0], -bone[1])) < np.radians(10)
        # The painted joints sit where the labels say.
        for joint in (wrist, middle_mcp):
            u, v = np.round(sample["uv"][joint]).astype(int)
            np.testing.assert_allclose(sample["images"][v, u], JOINT_COLOURS[joint], atol=40)
    rotated = RenderedHandDataset([renders], pool, augment=UPRIGHT_AUGMENT, framing=framing)
    angles = []
    for seed in range(8):
        sample = rotated.sample(1, np.random.default_rng(seed))
        up = sample["uv"][middle_mcp] - sample["uv"][wrist]
        angles.append(np.degrees(np.arctan2(up[0], -up[1])))
    assert max(np.abs(angles)) <= 30.0 + 1e-6 and np.ptp(angles) > 10.0
