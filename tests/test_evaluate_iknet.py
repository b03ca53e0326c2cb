"""training.evaluation.evaluate_iknet: IKNet and the swing baseline on sampled poses and on DetNet's predictions
(posdata)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime
import pytest

from addon.core import analytic_ik, kinematics
from addon.core.assets import DETNET_MODEL, asset_path
from addon.core.hand_model import default_hand_model
from addon.core.model_contract import IKNET_CONTRACT
from addon.core.skeleton import NUM_JOINTS
from training.evaluation import evaluate_iknet, posdata
from training.models.iknet import INPUT_ROWS
from training.render.pose_sampler import PoseSampler

SAMPLES = 8
DETNET_ERROR = 0.05
"""The stand-in DetNet's per-coordinate Gaussian error, in reference-bone units."""
HEADLINE = ("rotation_deg", "fk_mm", "twist_deg")


@pytest.fixture(scope="module")
def iknet_onnx(tmp_path_factory) -> Path:
    """A stand-in IKNet in ONNX with the product's input and output: ``(N, 84, 3)`` features → ``(N, 21, 4)`` unit
    quaternions, a fixed random linear map normalised (built directly: exporting a torch model takes a minute)."""
    weights = np.random.default_rng(0).normal(size=(INPUT_ROWS * 3, NUM_JOINTS * 4)).astype(np.float32)
    constants = {
        "weights": weights,
        "flat": np.array([-1, INPUT_ROWS * 3], np.int64),
        "quaternions": np.array([-1, NUM_JOINTS, 4], np.int64),
    }
    graph = onnx.helper.make_graph(
        [
            onnx.helper.make_node("Reshape", ["features", "flat"], ["rows"]),
            onnx.helper.make_node("MatMul", ["rows", "weights"], ["raw"]),
            onnx.helper.make_node("Reshape", ["raw", "quaternions"], ["unnormalised"]),
            onnx.helper.make_node("LpNormalization", ["unnormalised"], ["quat_global"], axis=-1, p=2),
        ],
        "iknet_stand_in",
        [onnx.helper.make_tensor_value_info("features", onnx.TensorProto.FLOAT, ["N", INPUT_ROWS, 3])],
        [onnx.helper.make_tensor_value_info("quat_global", onnx.TensorProto.FLOAT, ["N", NUM_JOINTS, 4])],
        [onnx.numpy_helper.from_array(value, name) for name, value in constants.items()],
    )
    model = onnx.helper.make_model(graph, opset_imports=[onnx.helper.make_opsetid("", 18)])
    onnx.helper.set_model_props(model, IKNET_CONTRACT)  # the contract the product's IKNet files carry
    onnx.checker.check_model(model)
    path = tmp_path_factory.mktemp("model") / "iknet.onnx"
    onnx.save(model, path)
    return path


def write_posdata_file(path: Path, count: int, seed: int) -> Path:
    """A posdata file as ``training.evaluation.posdata`` writes it, of sampled poses: ``xyz_true`` is the normalised FK
    of the labels, ``xyz_pred`` that plus ``DETNET_ERROR`` Gaussian noise (a stand-in DetNet)."""
    generator = np.random.default_rng(seed)
    poses = PoseSampler(default_hand_model()).sample(generator, count)
    xyz_true = kinematics.normalize_joints(poses.joints)
    arrays = {
        "xyz_pred": xyz_true + generator.normal(scale=DETNET_ERROR, size=xyz_true.shape),
        "xyz_true": xyz_true,
        "quat_global": poses.quat_global,
        "beta": poses.beta,
        "confidence": np.ones((count, NUM_JOINTS)),
        "dataset_index": np.arange(count),
    }
    metadata = {"format": posdata.FORMAT, "detnet_sha256": "ab" * 32, "data_dirs": ["test"], "augment": "mild"}
    posdata.write_posdata(path, arrays, metadata)
    return path


@pytest.fixture(scope="module")
def posdata_files(tmp_path_factory) -> list[Path]:
    folder = tmp_path_factory.mktemp("posdata")
    return [write_posdata_file(folder / f"posdata_{seed}.npz", count, seed) for seed, count in ((1, 5), (2, 3))]


def evaluate_cli(argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[dict, str]:
    """The JSON and the printed output of ``evaluate_iknet.main(argv)``."""
    out = tmp_path / "evaluation.json"
    evaluate_iknet.main([*argv, "--json", str(out)])
    return json.loads(out.read_text()), capsys.readouterr().out


def headline(metrics: dict) -> list[float]:
    return [metrics[name] for name in HEADLINE]


def test_detnet_input_is_fed_to_iknet_as_the_pipeline_feeds_it(posdata_files):
    model = default_hand_model()
    data = posdata.load_posdata(posdata_files, model)
    built = evaluate_iknet.posdata_input(data, model)
    # addon.inference.pipeline: kinematics.iknet_input(xyz * mirror, rest_joints) with a right hand's mirror of ones.
    rest_joints = model.rest_joints(data.beta.astype(np.float64))
    expected = kinematics.iknet_input(data.xyz_pred.astype(np.float64), rest_joints)
    assert built.features.dtype == np.float32 and built.features.shape == (8, 84, 3)
    np.testing.assert_allclose(built.features, expected, atol=1e-6)
    np.testing.assert_array_equal(built.quat_global, data.quat_global)
    np.testing.assert_allclose(
        evaluate_iknet.swing_solver(built), analytic_ik.swing_ik(data.xyz_pred.astype(np.float64), rest_joints)
    )


def test_cli_scores_iknet_and_the_baseline_on_detnet_predictions_against_the_labels(
    iknet_onnx, posdata_files, tmp_path, capsys
):
    argv = ["--onnx", str(iknet_onnx), "--samples", str(SAMPLES)]
    results, printed = evaluate_cli(
        [*argv, "--posdata", str(posdata_files[0]), "--posdata", str(posdata_files[1])], tmp_path, capsys
    )
    assert list(results) == ["clean", "noisy_5mm", "detnet"]
    assert all(list(methods) == ["iknet", "swing_baseline"] for methods in results.values())

    # Independently: both files' rows, IKNet fed as the pipeline feeds it, both methods against the labels.
    model = default_hand_model()
    with np.load(posdata_files[0]) as first, np.load(posdata_files[1]) as second:
        xyz_pred, quat_true, beta = (
            np.concatenate([first[name], second[name]]).astype(np.float64)
            for name in ("xyz_pred", "quat_global", "beta")
        )
    rest_joints = model.rest_joints(beta)
    session = onnxruntime.InferenceSession(str(iknet_onnx), providers=["CPUExecutionProvider"])
    features = kinematics.iknet_input(xyz_pred, rest_joints).astype(np.float32)
    predicted = {
        "iknet": session.run(None, {"features": features})[0].astype(np.float64),
        "swing_baseline": analytic_ik.swing_ik(xyz_pred, rest_joints),
    }
    for method, quat in predicted.items():
        expected = evaluate_iknet.ik_metrics(quat, quat_true, model.joint_template)
        assert headline(results["detnet"][method]) == pytest.approx(headline(expected), rel=1e-5), method
    # DetNet's error shows: the swing baseline reproduces clean joints, not the stand-in's noisy ones.
    assert results["detnet"]["swing_baseline"]["fk_mm"] > 3.0 * results["clean"]["swing_baseline"]["fk_mm"]

    rows = [line.split() for line in printed.splitlines() if line.startswith("detnet ")]
    assert [row[:2] for row in rows] == [["detnet", "iknet"], ["detnet", "swing_baseline"]]
    assert float(rows[0][2]) == pytest.approx(results["detnet"]["iknet"]["rotation_deg"], abs=0.006)
    assert f"detnet: 5 DetNet predictions from {posdata_files[0]}" in printed
    assert f"detnet: 3 DetNet predictions from {posdata_files[1]}" in printed


def test_without_posdata_the_sampled_inputs_are_scored_as_before(iknet_onnx, posdata_files, tmp_path, capsys):
    argv = ["--onnx", str(iknet_onnx), "--samples", str(SAMPLES)]
    plain, printed = evaluate_cli(argv, tmp_path, capsys)
    assert list(plain) == ["clean", "noisy_5mm"] and "detnet" not in printed
    assert printed.startswith(f"{SAMPLES} held-out sampled poses (seed {evaluate_iknet.EVALUATION_SEED})\ninput ")
    with_posdata, _ = evaluate_cli([*argv, "--posdata", str(posdata_files[0])], tmp_path, capsys)
    assert {name: with_posdata[name] for name in plain} == plain

    # The clean input: EVALUATION_SEED's sampled poses, IKNet fed their exact joints.
    model = default_hand_model()
    poses = PoseSampler(model).sample(np.random.default_rng(evaluate_iknet.EVALUATION_SEED), SAMPLES)
    session = onnxruntime.InferenceSession(str(iknet_onnx), providers=["CPUExecutionProvider"])
    features = kinematics.iknet_input(poses.joints, poses.rest_joints).astype(np.float32)
    quat = session.run(None, {"features": features})[0].astype(np.float64)
    expected = evaluate_iknet.ik_metrics(quat, poses.quat_global, model.joint_template)
    assert headline(plain["clean"]["iknet"]) == pytest.approx(headline(expected), rel=1e-9)


def test_a_bad_posdata_file_is_named(iknet_onnx, tmp_path, capsys):
    argv = ["--onnx", str(iknet_onnx), "--samples", str(SAMPLES)]
    with pytest.raises(SystemExit):
        evaluate_iknet.main([*argv, "--posdata", str(tmp_path / "missing.npz")])
    assert "missing.npz: no such posdata file" in capsys.readouterr().err
    np.savez(tmp_path / "other.npz", xyz=np.zeros(3))
    with pytest.raises(SystemExit):
        evaluate_iknet.main([*argv, "--posdata", str(tmp_path / "other.npz")])
    assert "other.npz: not a posdata file" in capsys.readouterr().err


def test_a_model_or_option_it_cannot_use_is_named_before_the_evaluation(iknet_onnx, tmp_path, capsys):
    detnet = asset_path(DETNET_MODEL)
    cases = [
        (["--onnx", str(tmp_path / "none.onnx")], "none.onnx"),
        (["--onnx", str(detnet)], "detnet.onnx"),
        (["--onnx", str(iknet_onnx), "--samples", "0"], "--samples must be at least 1 (got 0)"),
        (["--onnx", str(iknet_onnx), "--json", str(tmp_path / "no" / "x.json")], "x.json: needs an existing folder"),
    ]
    for argv, message in cases:
        with pytest.raises(SystemExit):
            evaluate_iknet.main(argv)
        error = capsys.readouterr().err
        assert message in error and "Traceback" not in error
