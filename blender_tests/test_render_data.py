"""The training renderer, tiny renders (64×64, 2 samples): same seed → same labels and images, labels that
project consistently and land on the rendered hand, a resumed run that leaves complete shards alone, held-out
skin tones and a forearm that never reaches the camera."""

import json

import cv2
import numpy as np
import pytest

from addon.core import rotations
from addon.core.hand_model import default_hand_model
from addon.inference.placement import project
from training.render.pose_sampler import PoseSampler
from training.render.render_data import main
from training.render.render_params import (
    FOREARM_NEAREST_M,
    HELD_OUT_TONES,
    forearm_length,
    forearm_mesh,
    sample_image,
    sample_shard,
    sample_tone,
)

ARGS = ["--count", "2", "--seed", "5", "--size", "64", "--samples", "2", "--shard-size", "2"]


def labels(folder):
    with np.load(folder / "shard_00000" / "labels.npz") as data:
        return {name: data[name] for name in data.files}


def image(folder, k):
    return cv2.imread(str(folder / "shard_00000" / f"{k:05d}.png"), cv2.IMREAD_UNCHANGED)


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("renders") / "a"
    main(["--out", str(out), *ARGS])
    return out


def test_same_seed_gives_identical_labels_and_close_images(first_run, tmp_path):
    main(["--out", str(tmp_path / "b"), *ARGS])
    first, second = labels(first_run), labels(tmp_path / "b")
    assert sorted(first) == ["beta", "index", "intrinsics", "quat_global", "tone", "uv", "visible", "xyz"]
    for name in first:
        np.testing.assert_array_equal(first[name], second[name], err_msg=name)
    for k in range(2):
        a, b = image(first_run, k).astype(float), image(tmp_path / "b", k).astype(float)
        assert a.shape == (64, 64, 4)
        assert np.abs(a - b).mean() < 1.0


def test_labels_project_onto_the_rendered_hand(first_run):
    data = labels(first_run)
    assert data["uv"].shape == (2, 21, 2) and data["xyz"].shape == (2, 21, 3)
    np.testing.assert_allclose(project(data["xyz"], data["intrinsics"]), data["uv"], atol=1e-9)
    assert np.all((data["uv"] >= -0.5) & (data["uv"] <= 63.5))
    assert np.all(data["xyz"][..., 2] > 0.05)
    np.testing.assert_allclose(np.linalg.norm(data["quat_global"], axis=-1), 1.0)
    for k in range(2):
        alpha = image(first_run, k)[..., 3]
        u, v = np.round(data["uv"][k]).astype(int).T
        # Visible joints lie inside the hand's silhouette (a joint is inside the mesh; tips on its surface).
        covered = alpha[v, u] > 0
        assert covered[data["visible"][k]].mean() >= 0.9
    manifest = json.loads((first_run / "manifest.json").read_text())
    assert (manifest["seed"], manifest["count"], manifest["size"], manifest["samples"]) == (5, 2, 64, 2)
    assert manifest["split"] == "train"
    assert manifest["shards"] == [{"name": "shard_00000", "first": 0, "count": 2}]


def test_resume_skips_complete_shards_and_redoes_incomplete_ones(tmp_path):
    args = ["--out", str(tmp_path), "--count", "3", "--seed", "2", "--size", "64"]
    args += ["--samples", "1", "--shard-size", "2"]
    main(args)
    complete = sorted((tmp_path / "shard_00000").iterdir())
    stamps = {path.name: path.stat().st_mtime_ns for path in complete}
    expected = labels(tmp_path)
    (tmp_path / "shard_00001" / "labels.npz").unlink()  # as if the run stopped while rendering shard 1
    main(args)
    assert {path.name: path.stat().st_mtime_ns for path in (tmp_path / "shard_00000").iterdir()} == stamps
    with np.load(tmp_path / "shard_00001" / "labels.npz") as data:
        np.testing.assert_array_equal(data["index"], [2])
    np.testing.assert_array_equal(labels(tmp_path)["uv"], expected["uv"])
    with pytest.raises(SystemExit, match="made with samples 1, not 4"):
        main([*args[:-4], "--samples", "4", "--shard-size", "2"])  # other settings into the same folder


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--count", "0"], "--count must be at least 1 (got 0)"),
        (["--shard-size", "0"], "--shard-size must be at least 1 (got 0)"),
        (["--seed", "-1"], "--seed and --threads must be 0 or more"),
    ],
)
def test_numbers_a_render_cannot_use_are_refused_before_any_folder(tmp_path, capsys, options, message):
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path / "renders"), "--count", "4", "--seed", "0", *options])
    assert message in capsys.readouterr().err and not (tmp_path / "renders").exists()
    (tmp_path / "taken").write_text("a file")
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path / "taken"), "--count", "4", "--seed", "0"])
    assert "taken: is a file" in capsys.readouterr().err


def test_test_split_renders_only_the_held_out_skin_tones():
    generator = np.random.default_rng(0)
    bands = np.array(HELD_OUT_TONES)
    for split, expected in (("train", False), ("test", True)):
        tones = np.array([sample_tone(generator, split) for _ in range(2000)])
        held_out = ((tones[:, None] >= bands[:, 0]) & (tones[:, None] < bands[:, 1])).any(axis=1)
        assert np.all(held_out == expected), split
        assert tones.min() >= 0.0 and tones.max() <= 1.0
    assert np.ptp(tones) > 0.6  # the test split still spans dark to light


def test_forearm_stays_in_front_of_the_camera():
    model = default_hand_model()
    shard = sample_shard(0, 0, model.num_betas, 8)
    rest = model.rest_joints(shard.beta)
    sampler = PoseSampler(model)
    shortened = 0
    for index in range(200):
        params = sample_image(0, index, (128, 128), sampler, rest, "train")
        length = forearm_length(shard, params, rest)
        shortened += length < shard.forearm_length
        vertices, _ = forearm_mesh(shard, rest, length)
        turn = rotations.to_matrix(rotations.multiply(params.quat_global[0], rotations.conjugate(params.forearm_bend)))
        far_end = turn @ vertices[-1] + params.root_cam
        assert far_end[2] >= FOREARM_NEAREST_M - 1e-9 or length == pytest.approx(0.03)
    assert 0 < shortened < 200  # arms pointing at the camera are cut, the others keep their length
