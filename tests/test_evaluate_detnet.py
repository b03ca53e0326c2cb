import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from addon.core.skeleton import JOINT_INDEX, JOINT_NAMES, ROOT_JOINT
from addon.inference.placement import project
from addon.inference.runners import Detections
from tests.test_hand_datasets import hand_in_camera, paint, write_freihand
from training.data.backgrounds import TEST_BACKGROUNDS
from training.evaluation import evaluate_detnet
from training.evaluation.detnet_metrics import auc, compute_metrics, confidence_metrics, errors_3d_mm, pck, summary_2d
from training.evaluation.evaluate_detnet import predict, sample_indices
from training.export.export_model import export_detnet

RENDER_SIZE = 256


def test_auc_of_known_error_distributions():
    assert auc(np.full(100, 10.0)) == 1.0
    assert pck(np.full(100, 10.0), np.array([5.0, 10.0, 20.0])).tolist() == [0.0, 1.0, 1.0]
    assert auc(np.full(100, 60.0)) == 0.0
    # Errors 10, 30 and 60 mm: PCK is 1/3 below 30 mm and 2/3 from 30 mm on; with 1 mm steps the trapezoids
    # give 9 · 1/3 + (1/3 + 2/3) / 2 + 20 · 2/3 over the 30 mm range.
    assert auc(np.array([10.0, 30.0, 60.0])) == pytest.approx((9 / 3 + 0.5 + 40 / 3) / 30)


def test_2d_pck_thresholds_are_fractions_of_the_128_pixel_crop():
    errors = np.array([[6.3, 6.5, 12.7, 25.5, 26.0]])
    figures = summary_2d(errors, np.ones_like(errors, dtype=bool), 128.0)
    assert figures["pck"] == pytest.approx({"0.05": 0.2, "0.1": 0.6, "0.2": 0.8})
    assert figures["mean_error_px"] == pytest.approx(errors.mean())
    assert summary_2d(errors, np.zeros_like(errors, dtype=bool), 128.0) is None


def test_3d_errors_are_root_relative_and_scaled_by_the_true_bone():
    rng = np.random.default_rng(0)
    truth = rng.normal(size=(2, 21, 3))
    truth -= truth[:, ROOT_JOINT : ROOT_JOINT + 1]
    predicted = truth + np.array([0.5, -0.2, 0.1])  # a shifted root is not an error
    predicted[1, JOINT_INDEX["index_tip"]] += [0.0, 0.1, 0.0]
    errors = errors_3d_mm(predicted, truth, np.array([0.08, 0.09]))
    expected = np.zeros((2, 21))
    expected[1, JOINT_INDEX["index_tip"]] = 9.0  # 0.1 reference bones of 90 mm
    np.testing.assert_allclose(errors, expected, atol=1e-9)


def _labels(errors_px: np.ndarray, occluded: np.ndarray) -> dict[str, np.ndarray]:
    """Labels of ``N`` samples whose predictions are off by ``errors_px`` along u and by 10 × that in mm."""
    n = len(errors_px)
    uv = np.full((n, 21, 2), 64.0)
    xyz = np.zeros((n, 21, 3))
    xyz_predicted = xyz.copy()
    xyz_predicted[..., 0] = errors_px / 100.0  # reference bone of 1 m: 10 mm per crop pixel of error
    xyz_predicted[:, ROOT_JOINT] = 0.0
    return {
        "uv": uv,
        "xyz": xyz,
        "visible": np.ones((n, 21), bool),
        "has_3d": np.ones(n, bool),
        "bone_m": np.ones(n),
        "occluded": occluded,
        "uv_predicted": uv + np.stack((errors_px, np.zeros_like(errors_px)), axis=-1),
        "xyz_predicted": xyz_predicted,
    }


def test_metrics_split_by_self_occlusion_and_per_joint():
    errors = np.ones((4, 21))
    occluded = np.zeros((4, 21), bool)
    occluded[:, JOINT_INDEX["thumb_tip"]] = True
    errors[:, JOINT_INDEX["thumb_tip"]] = 5.0
    metrics = compute_metrics(_labels(errors, occluded))
    assert set(metrics["2d"]) == set(metrics["3d"]) == {"all", "unoccluded", "occluded"}
    assert metrics["2d"]["occluded"]["mean_error_px"] == pytest.approx(5.0)
    assert metrics["2d"]["occluded"]["joints"] == 4 and metrics["2d"]["unoccluded"]["joints"] == 80
    assert metrics["3d"]["occluded"]["mean_error_mm"] == pytest.approx(50.0)
    assert metrics["3d"]["unoccluded"]["auc_20_50"] == pytest.approx(1.0)
    assert metrics["3d"]["all"]["pck_curve"][10] == pytest.approx(80 / 84)  # 10 mm: all but the thumb tips
    assert metrics["per_joint_2d_px"]["thumb_tip"] == pytest.approx(5.0)
    assert metrics["per_joint_3d_mm"]["middle_mcp"] == 0.0
    assert list(metrics["per_joint_3d_mm"]) == list(JOINT_NAMES)
    assert set(compute_metrics(_labels(errors, np.zeros((4, 21), bool)))["2d"]) == {"all"}


def test_samples_are_a_seeded_subset():
    assert sample_indices(5, None, 0).tolist() == [0, 1, 2, 3, 4]
    chosen = sample_indices(100, 10, 3)
    assert chosen.tolist() == sample_indices(100, 10, 3).tolist() == sorted(set(chosen.tolist()))
    assert chosen.tolist() != sample_indices(100, 10, 4).tolist()


class _IndexedSamples:
    """Crops whose pixels hold their index; uv the index too; the generator's first draw goes into ``xyz``."""

    def __len__(self) -> int:
        return 10

    def sample(self, index: int, generator: np.random.Generator) -> dict[str, np.ndarray]:
        return {
            "images": np.full((128, 128, 3), index, np.uint8),
            "uv": np.full((21, 2), float(index), np.float32),
            "xyz": np.full((21, 3), generator.random(), np.float32),
            "visible": np.ones(21, bool),
            "has_3d": np.array(True),
            "bone_m": np.array(0.09, np.float32),
        }


def test_predict_batches_in_order_with_a_generator_per_sample(monkeypatch):
    monkeypatch.setattr(evaluate_detnet, "CHUNK", 3)

    def detect(crops: np.ndarray) -> Detections:
        value = crops[:, 0, 0, 0].astype(np.float32)
        uv = np.repeat(value[:, None, None], 21, 1).repeat(2, 2)
        return Detections(uv, np.zeros((len(crops), 21, 3)), np.repeat(value[:, None] / 10.0, 21, 1))

    indices = np.array([1, 4, 5, 8, 9])
    labels = predict(detect, _IndexedSamples(), indices, seed=7)
    np.testing.assert_array_equal(labels["uv_predicted"][:, 0, 0], indices)
    np.testing.assert_array_equal(labels["uv"][:, 0, 0], indices)
    np.testing.assert_allclose(labels["confidence_predicted"][:, 0], indices / 10.0, rtol=1e-6)
    first_draws = [np.random.default_rng((7, i)).random() for i in indices]
    np.testing.assert_allclose(labels["xyz"][:, 0, 0], first_draws, rtol=1e-6)
    assert labels["occluded"].shape == (5, 21) and not labels["occluded"].any()


def test_data_dir_needs_backgrounds(capsys):
    with pytest.raises(SystemExit):
        evaluate_detnet.parse_args(["--onnx", "m.onnx", "--data-dir", "a"])
    assert "--data-dir needs --backgrounds" in capsys.readouterr().err


@pytest.fixture(scope="module")
def untrained_detnet(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("model") / "detnet.onnx"
    export_detnet(None, "lite", path)
    return path


def test_evaluation_of_an_onnx_model_on_freihand_writes_its_report(untrained_detnet, tmp_path, capsys):
    root = write_freihand(tmp_path / "freihand", "evaluation", [hand_in_camera(seed) for seed in range(4)])
    out = tmp_path / "out"
    argv = ["--onnx", str(untrained_detnet), "--freihand", str(root), "--samples", "3", "--seed", "1"]
    evaluate_detnet.main([*argv, "--out", str(out)])
    report = json.loads((out / "metrics.json").read_text())
    settings = report["settings"]
    assert settings["samples"] == 3 and settings["dataset_size"] == 4 and settings["seed"] == 1
    assert len(settings["onnx_sha256"]) == 64 and settings["data"]["dataset"] == "freihand"
    assert settings["root_joint"] == "middle_mcp"
    metrics = report["metrics"]
    assert set(metrics["2d"]) == {"all"}  # FreiHAND has no occlusion labels
    assert metrics["2d"]["all"]["joints"] == 63 and metrics["3d"]["all"]["joints"] == 63
    for value in (*metrics["2d"]["all"]["pck"].values(), metrics["3d"]["all"]["auc_20_50"]):
        assert 0.0 <= value <= 1.0
    curve = np.array(metrics["3d"]["all"]["pck_curve"])
    assert len(curve) == 51 and np.all(np.diff(curve) >= 0) and curve[0] == pytest.approx(1 / 21)  # the root
    assert 0.0 < metrics["2d"]["all"]["mean_error_px"] < 128 * np.sqrt(2)
    assert metrics["3d"]["all"]["mean_error_mm"] > 0.0
    plot = cv2.imread(str(out / "pck_3d.png"))
    assert plot is not None and plot.shape[0] > 100
    table = (out / "metrics.md").read_text()
    assert "| all |" in table and "| thumb_tip |" in table
    assert "| all |" in capsys.readouterr().out


def write_render(folder: Path, hands: list[np.ndarray], hidden: str) -> Path:
    """One complete shard of ``training.render.render_data``'s layout: RGBA renders of the hands, ``hidden`` joint
    hidden."""
    shard = folder / "shard_00000"
    shard.mkdir(parents=True)
    K = np.array([[300.0, 0.0, (RENDER_SIZE - 1) / 2], [0.0, 300.0, (RENDER_SIZE - 1) / 2], [0.0, 0.0, 1.0]])
    uv = project(np.stack(hands), K)
    for k in range(len(hands)):
        rgb = paint(uv[k], RENDER_SIZE)
        alpha = np.where(rgb.any(axis=-1), 255, 0).astype(np.uint8)
        bgra = cv2.cvtColor(np.dstack((rgb, alpha)), cv2.COLOR_RGBA2BGRA)
        assert cv2.imwrite(str(shard / f"{k:05d}.png"), bgra)
    visible = np.ones((len(hands), 21), bool)
    visible[:, JOINT_INDEX[hidden]] = False
    np.savez(shard / "labels.npz", uv=uv, xyz=np.stack(hands), visible=visible)
    return folder


def write_backgrounds(folder: Path) -> Path:
    """Smooth random photos under the names of ``TEST_BACKGROUNDS``."""
    folder.mkdir()
    rng = np.random.default_rng(5)
    for name in TEST_BACKGROUNDS:
        photo = cv2.resize(rng.integers(0, 255, (8, 8, 3), dtype=np.uint8), (200, 160), interpolation=cv2.INTER_CUBIC)
        assert cv2.imwrite(str(folder / name), photo)
    return folder


def test_evaluation_on_rendered_data_uses_the_test_backgrounds_and_is_deterministic(untrained_detnet, tmp_path):
    renders = write_render(tmp_path / "renders", [hand_in_camera(seed) for seed in range(5)], hidden="thumb_tip")
    backgrounds = write_backgrounds(tmp_path / "backgrounds")
    argv = ["--onnx", str(untrained_detnet), "--data-dir", str(renders), "--backgrounds", str(backgrounds)]
    reports = []
    for seed, out in ((2, "first"), (2, "again"), (3, "other")):
        evaluate_detnet.main([*argv, "--seed", str(seed), "--out", str(tmp_path / out)])
        reports.append(json.loads((tmp_path / out / "metrics.json").read_text()))
    first, again, other = reports
    assert again["metrics"] == first["metrics"]
    assert other["metrics"] != first["metrics"]  # other backgrounds, other predictions
    data = first["settings"]["data"]
    assert data["dataset"] == "rendered" and data["paths"] == [str(renders)]
    assert data["background_names"] == list(TEST_BACKGROUNDS)
    metrics = first["metrics"]
    assert metrics["2d"]["occluded"]["joints"] == 5 and metrics["3d"]["occluded"]["joints"] == 5
    assert metrics["2d"]["unoccluded"]["joints"] == 100 and metrics["2d"]["all"]["joints"] == 105
    for group in ("all", "unoccluded", "occluded"):
        assert 0.0 <= metrics["3d"][group]["auc_20_50"] <= 1.0
    confidence = metrics["confidence"]
    assert confidence["hand"]["crops"] == confidence["background"]["crops"] == 5
    for group in ("hand", "background"):
        assert 0.0 < confidence[group]["p5"] <= confidence[group]["p50"] <= confidence[group]["p95"] < 1.0
    assert "crops without a hand" in (tmp_path / "first" / "metrics.md").read_text()
    assert first["settings"]["crop_views"] == [[0.0, 1.0]]

    evaluate_detnet.main([*argv, "--seed", "2", "--crop-views", "3", "--out", str(tmp_path / "views")])
    views = json.loads((tmp_path / "views" / "metrics.json").read_text())
    assert views["settings"]["crop_views"] == [[0.0, 1.0], [10.0, 1.1], [-10.0, 1.1]]
    assert views["metrics"]["confidence"] == first["metrics"]["confidence"]  # the crop's own, as the tracker's
    assert views["metrics"]["2d"] != first["metrics"]["2d"]


def test_confidence_separation_is_the_chance_a_hand_crop_is_the_more_confident():
    hand = np.array([0.9, 0.6, 0.2])[:, None].repeat(21, axis=1)
    background = np.array([0.1, 0.6, 0.7, 0.05])[:, None].repeat(21, axis=1)
    figures = confidence_metrics(hand, background)
    # Pairs won: 0.9 beats all 4; 0.6 beats 2 and ties 1; 0.2 beats 2 → (4 + 2.5 + 2) / 12.
    assert figures["separation"] == pytest.approx(8.5 / 12)
    assert figures["hand"]["p50"] == pytest.approx(0.6) and figures["background"]["mean"] == pytest.approx(0.3625)
    assert confidence_metrics(background, background)["separation"] == pytest.approx(0.5)


def test_a_file_as_the_report_folder_is_refused_before_the_evaluation(untrained_detnet, tmp_path, capsys):
    (tmp_path / "report").write_text("a file")
    renders = write_render(tmp_path / "renders", [hand_in_camera(0)], hidden="thumb_tip")
    argv = ["--onnx", str(untrained_detnet), "--data-dir", str(renders), "--backgrounds", str(tmp_path)]
    with pytest.raises(SystemExit):
        evaluate_detnet.main([*argv, "--out", str(tmp_path / "report")])
    assert "report: is a file; it names the report's folder" in capsys.readouterr().err
