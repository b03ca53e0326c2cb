import argparse
import hashlib
import json
import re

import numpy as np
import onnx
import onnxruntime
import pytest
import torch
from onnx import numpy_helper

from addon.core.assets import DETNET_MODEL, IKNET_MODEL, asset_path
from addon.core.crop_framing import CropFraming
from training import train_detnet, train_iknet
from training.data.detnet_data import ToyHandConfig, ToyHandDataset
from training.export.export_model import export_detnet, readout_parity, sample_hand_crops
from training.export.iknet_import import iknet_checkpoint_from_onnx
from training.export.metadata import read_metadata
from training.export.onnx_import import detnet_checkpoint_from_onnx
from training.models.detnet import DetNet, DetNetConfig, DetNetInference
from training.models.iknet import IKNet, IKNetConfig
from training.models.landmark_detnet import LandmarkDetNet, LandmarkDetNetInference
from training.models.variants import build_detnet
from training.runs.loop import LoopConfig, load_checkpoint, train
from training.runs.loop_cli import add_loop_arguments, train_from_arguments
from training.train_detnet import DetNetTask, load_source

ONE_STEP = LoopConfig(steps=1, batch_size=2, learning_rate=1e-5, warmup_steps=1, log_every=1, checkpoint_every=1)


@pytest.fixture(scope="module")
def trained_lite(tmp_path_factory):
    """A lite DetNet trained one step on toy hands and exported: a file with the BatchNorm stem to unfold."""
    folder = tmp_path_factory.mktemp("lite")
    train(DetNetTask(DetNetConfig(variant="lite"), ToyHandDataset()), ONE_STEP, folder / "run", progress=False)
    export_detnet(folder / "run" / "checkpoint.pt", "lite", folder / "lite.onnx")
    return folder / "lite.onnx"


def read_initializer(path, name):
    (tensor,) = [tensor for tensor in onnx.load(str(path)).graph.initializer if tensor.name == name]
    return torch.from_numpy(numpy_helper.to_array(tensor).copy())


def shipped_outputs(crops):
    session = onnxruntime.InferenceSession(str(asset_path(DETNET_MODEL)), providers=["CPUExecutionProvider"])
    return session.run(None, {"images": crops.numpy()})


def rebuilt_outputs(checkpoint, crops, training_mode, uv_source="heatmaps"):
    detnet = build_detnet(DetNetConfig(**checkpoint["model_config"]))
    detnet.load_state_dict(checkpoint["model"])
    detnet.train(training_mode)
    landmark_net = isinstance(detnet, LandmarkDetNet)
    graph = LandmarkDetNetInference(detnet, uv_source) if landmark_net else DetNetInference(detnet)
    with torch.no_grad():
        return [output.numpy() for output in graph(crops)]


def test_the_shipped_detnet_rebuilt_from_onnx_computes_what_the_file_does():
    metadata = read_metadata(asset_path(DETNET_MODEL))
    crops = sample_hand_crops(CropFraming.from_metadata(metadata))
    checkpoint = detnet_checkpoint_from_onnx(asset_path(DETNET_MODEL), crops)
    expected = shipped_outputs(crops)
    uv_source = metadata.get("readout.uv_source", "heatmaps")

    assert readout_parity(expected, rebuilt_outputs(checkpoint, crops, False, uv_source)) <= 1e-5
    # In training, BatchNorm uses the batch's statistics: on the calibration crops those are the ones it took.
    assert readout_parity(expected, rebuilt_outputs(checkpoint, crops, True, uv_source)) <= 1e-4


def test_a_rebuilt_detnets_stem_has_its_initial_norm_and_batchnorm_its_statistics_on_the_calibration_crops(
    trained_lite,
):
    crops = sample_hand_crops()
    rebuilt = detnet_checkpoint_from_onnx(trained_lite, crops)["model"]
    stem = DetNet(DetNetConfig(variant="lite")).trunk.stem[0][0]
    folded_weight = read_initializer(trained_lite, "detnet.trunk.stem.0.0.weight")
    stem_output = torch.nn.functional.conv2d(
        (crops / 255.0 - 0.5).permute(0, 3, 1, 2), folded_weight, stride=stem.stride, padding=stem.padding
    )
    # Xavier-uniform: 27 entries a channel (3 × 3 × 3), each of variance 2 / (27 + 24 · 9).
    initial_norm = (27 * 2 / (27 + 24 * 9)) ** 0.5
    scale = initial_norm / folded_weight.flatten(1).norm(dim=1)

    weight = rebuilt["trunk.stem.0.0.weight"]
    assert torch.allclose(weight.flatten(1).norm(dim=1), torch.full((24,), initial_norm), rtol=1e-5)
    assert torch.allclose(weight, scale[:, None, None, None] * folded_weight, rtol=1e-5, atol=1e-7)
    mean, variance = stem_output.mean(dim=(0, 2, 3)), stem_output.var(dim=(0, 2, 3), unbiased=False)
    assert torch.allclose(rebuilt["trunk.stem.0.1.running_mean"], scale * mean, rtol=1e-4, atol=1e-6)
    assert torch.allclose(rebuilt["trunk.stem.0.1.running_var"], scale**2 * variance, rtol=1e-4, atol=1e-7)
    assert torch.allclose(rebuilt["trunk.stem.0.1.weight"], torch.sqrt(variance + 1e-5 / scale**2), rtol=1e-4)


def test_a_fine_tune_from_the_shipped_onnx_continues_its_batches_and_lineage(tmp_path):
    shipped = asset_path(DETNET_MODEL)
    metadata = read_metadata(shipped)
    shipped_step = json.loads(metadata["training_config"])["step"]
    shipped_ancestors = json.loads(metadata["training_data"]).get("initialised_from", [])
    config = DetNetConfig(**json.loads(metadata["training_config"])["model"])
    task = DetNetTask(config, ToyHandDataset(ToyHandConfig(crop_size=CropFraming.from_metadata(metadata).size)))

    run = tmp_path / "run"
    train(task, ONE_STEP, run, progress=False, init_from=shipped, load_source=lambda path: load_source(path, task))
    checkpoint = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    out = tmp_path / "detnet.onnx"
    assert export_detnet(tmp_path / "run" / "checkpoint.pt", config.variant, out) <= 1e-4

    lineage_steps = shipped_step + sum(ancestor["step"] for ancestor in shipped_ancestors)
    assert checkpoint["first_batch"] == lineage_steps
    ancestors = json.loads(read_metadata(out)["training_data"])["initialised_from"]
    assert [(a["checkpoint"], a["step"]) for a in ancestors[1:]] == [
        (a["checkpoint"], a["step"]) for a in shipped_ancestors
    ]
    digest = hashlib.sha256(shipped.read_bytes()).hexdigest()[:12]
    assert ancestors[0]["checkpoint"].startswith(f"{shipped.name} (sha256 {digest}…, training commit ")
    assert ancestors[0]["step"] == shipped_step
    assert ancestors[0]["data_differences"]["dataset"] == "rendered"


def test_only_a_trained_detnet_file_can_be_rebuilt(tmp_path):
    untrained = tmp_path / "untrained.onnx"
    export_detnet(None, "lite", untrained)
    crops = torch.zeros(1, 128, 128, 3)
    for path in (asset_path(IKNET_MODEL), untrained):
        with pytest.raises(ValueError, match=rf"{re.escape(path.name)}: not a trained handmocap DetNet"):
            detnet_checkpoint_from_onnx(path, crops)


def test_the_shipped_iknet_rebuilt_from_onnx_computes_what_the_file_does_and_fine_tunes(tmp_path):
    shipped = asset_path(IKNET_MODEL)
    task = train_iknet.IKNetTask()
    checkpoint = train_iknet.load_source(shipped, task)
    iknet = IKNet(IKNetConfig(**checkpoint["model_config"]))
    iknet.load_state_dict(checkpoint["model"])
    features = task.batch(np.random.default_rng(0), train_iknet.CALIBRATION_SAMPLES)["features"]
    session = onnxruntime.InferenceSession(str(shipped), providers=["CPUExecutionProvider"])
    (expected,) = session.run(None, {"features": features.numpy()})
    with torch.no_grad():
        np.testing.assert_allclose(iknet.eval()(features).numpy(), expected, atol=1e-4)
        # In training, BatchNorm normalises by the batch: on the calibration batch, by the statistics it took.
        np.testing.assert_allclose(iknet.train()(features).numpy(), expected, atol=2e-4)
    hidden = [layer.weight for layer in iknet.layers if isinstance(layer, torch.nn.Linear)][:-1]
    assert all(torch.allclose(weight.norm(dim=1), torch.full((1024,), 3**-0.5)) for weight in hidden)

    train_iknet.main(
        ["--run-dir", str(tmp_path / "run"), "--init-from", str(shipped), "--steps", "1", "--batch-size", "64",
         "--warmup-steps", "1", "--no-progress"]
    )  # fmt: skip
    tuned = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert tuned["step"] == 1 and tuned["first_batch"] == checkpoint["first_batch"] + checkpoint["step"]
    assert tuned["data"]["initialised_from"]["checkpoint"].startswith(f"{shipped} (sha256 ")


def test_a_detnet_or_a_broken_file_is_refused_where_an_iknet_is_wanted(tmp_path):
    with pytest.raises(ValueError, match=r"detnet\.onnx: not a trained handmocap IKNet"):
        iknet_checkpoint_from_onnx(asset_path(DETNET_MODEL), torch.zeros(4, 84, 3))
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(b"not a protobuf")
    with pytest.raises(ValueError, match=r"broken\.onnx: not a handmocap ONNX model"):
        iknet_checkpoint_from_onnx(broken, torch.zeros(4, 84, 3))


def test_a_trainer_without_an_onnx_loader_refuses_an_exported_model(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_loop_arguments(parser, LoopConfig())
    args = parser.parse_args(["--run-dir", str(tmp_path / "run"), "--init-from", str(asset_path(IKNET_MODEL))])
    with pytest.raises(SystemExit):
        train_from_arguments(train_iknet.IKNetTask(), args, parser)
    assert "iknet.onnx: this trainer starts only from a run's checkpoint.pt" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_file_without_one_of_the_trunks_own_layers_is_refused_by_name(tmp_path):
    # Only MediaPipe's landmark heads (onnx_import.READOUT_ONLY_TRUNK_LAYERS) may be left out; a trunk convolution
    # missing is another model, not a read-out the file left out.
    model = onnx.load(str(asset_path(DETNET_MODEL)))
    missing = "detnet.trunk.layers.3.weight"
    kept = [tensor for tensor in model.graph.initializer if tensor.name != missing]
    assert len(kept) == len(model.graph.initializer) - 1
    del model.graph.initializer[:]
    model.graph.initializer.extend(kept)
    broken = tmp_path / "detnet.onnx"
    onnx.save(model, str(broken))
    crops = sample_hand_crops(CropFraming.from_metadata(read_metadata(asset_path(DETNET_MODEL))))
    with pytest.raises(ValueError, match=re.escape(f"no initializer {missing!r}")):
        detnet_checkpoint_from_onnx(broken, crops)


def test_wheel_trunk_takes_only_the_shipped_files_heads_onto_mediapipes_own_trunk(tmp_path, capsys):
    shipped = asset_path(DETNET_MODEL)
    config = DetNetConfig(variant="mediapipe", frozen_until=7)
    task = DetNetTask(
        config, ToyHandDataset(ToyHandConfig(crop_size=CropFraming.from_metadata(read_metadata(shipped)).size))
    )
    as_shipped = load_source(shipped, task)
    source = load_source(shipped, task, wheel_trunk=True)
    wheel = LandmarkDetNet(config).state_dict()

    assert source["model_config"]["frozen_until"] == 7 and as_shipped["model_config"]["frozen_until"] == 14
    trunk = [key for key in wheel if key.startswith("trunk.")]
    assert all(torch.equal(source["model"][key], wheel[key]) for key in trunk)
    assert any(not torch.equal(as_shipped["model"][key], wheel[key]) for key in trunk)  # the file trained its trunk
    heads = [key for key in wheel if not key.startswith("trunk.")]
    assert all(torch.equal(source["model"][key], as_shipped["model"][key]) for key in heads)

    with pytest.raises(SystemExit):
        train_detnet.main(["--run-dir", str(tmp_path / "run"), "--variant", "mediapipe", "--wheel-trunk"])
    assert "--wheel-trunk takes the heads from --init-from onto a --variant mediapipe DetNet" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--wheel-trunk needs a mediapipe DetNet"):
        load_source(shipped, DetNetTask(DetNetConfig(variant="lite"), ToyHandDataset()), wheel_trunk=True)
