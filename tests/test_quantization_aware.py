"""Quantisation-aware fine-tuning: a QDQ file computed in torch as onnxruntime computes it, its weights trained under
their own rounding and written back."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from onnx import TensorProto, helper, numpy_helper

from addon.core.assets import DETNET_INT8_MODEL, DETNET_MODEL, asset_path
from addon.inference.runners import DetNetRunner
from tests.qdq_models import blurred_images, quantised
from training.export.qdq_graph import QdqGraph, UnsupportedNodeError, source_weights
from training.export.quantization_aware import FineTuneSettings, fine_tune, write_weights
from training.export.quantize_detnet import quantize_detnet


def _float_network(path: Path) -> Path:
    """``(N, 3, 16, 16)`` → a stem convolution and ReLU, a depthwise one added back onto it, a bilinear ×2 upsampling,
    a 1 × 1 convolution to 4 maps and their sigmoid: ``(N, 4, 32, 32)`` (the kinds of node DetNet's graph has)."""
    rng = np.random.default_rng(0)
    initializers = [
        numpy_helper.from_array(rng.normal(0.0, 0.4, (8, 3, 3, 3)).astype(np.float32), "stem_w"),
        numpy_helper.from_array(rng.normal(0.0, 0.1, 8).astype(np.float32), "stem_b"),
        numpy_helper.from_array(rng.normal(0.0, 0.5, (8, 1, 3, 3)).astype(np.float32), "depthwise_w"),
        numpy_helper.from_array(rng.normal(0.0, 0.1, 8).astype(np.float32), "depthwise_b"),
        numpy_helper.from_array(rng.normal(0.0, 0.5, (4, 8, 1, 1)).astype(np.float32), "maps_w"),
        numpy_helper.from_array(rng.normal(0.0, 0.1, 4).astype(np.float32), "maps_b"),
        numpy_helper.from_array(np.array([1.0, 1.0, 2.0, 2.0], np.float32), "scales"),
    ]
    nodes = [
        helper.make_node("Conv", ["images", "stem_w", "stem_b"], ["stem"], name="stem", pads=[1, 1, 1, 1]),
        helper.make_node("Relu", ["stem"], ["stem_relu"], name="stem_relu"),
        helper.make_node(
            "Conv", ["stem_relu", "depthwise_w", "depthwise_b"], ["depthwise"], name="depthwise", pads=[1] * 4, group=8
        ),
        helper.make_node("Add", ["stem_relu", "depthwise"], ["residual"], name="residual"),
        helper.make_node(
            "Resize",
            ["residual", "", "scales"],
            ["upsampled"],
            name="upsample",
            mode="linear",
            coordinate_transformation_mode="half_pixel",
        ),
        helper.make_node("Conv", ["upsampled", "maps_w", "maps_b"], ["maps"], name="maps"),
        helper.make_node("Sigmoid", ["maps"], ["probabilities"], name="sigmoid"),
    ]
    graph = helper.make_graph(
        nodes,
        "stack",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, ["N", 3, 16, 16])],
        [helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, ["N", 4, 32, 32])],
        initializers,
    )
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), path)
    return path


def _onnxruntime(model: onnx.ModelProto, images: np.ndarray) -> np.ndarray:
    """``model``'s first output by onnxruntime's reference kernels (graph optimisations off: no fused int8 ones)."""
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    session = ort.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])
    return session.run(None, {session.get_inputs()[0].name: images})[0]


@pytest.fixture(scope="module")
def networks(tmp_path_factory) -> tuple[onnx.ModelProto, onnx.ModelProto]:
    folder = tmp_path_factory.mktemp("qdq")
    source = _float_network(folder / "float.onnx")
    return onnx.load(source), quantised(source, folder / "int8.onnx", blurred_images(32, 16, seed=1))


def test_the_torch_graph_computes_a_quantised_network_as_onnxruntime_does(networks):
    float_model, int8_model = networks
    images = blurred_images(8, 16, seed=2)
    float_found, int8_found = (
        QdqGraph(model)(torch.from_numpy(images))["probabilities"].detach().numpy()
        for model in (float_model, int8_model)
    )
    np.testing.assert_allclose(float_found, _onnxruntime(float_model, images), atol=1e-5)
    # A bilinear ×2 upsampling of quantised values lands a quarter of its outputs on rounding ties, which the last
    # float bit decides; torch's and onnxruntime's interpolations differ by 5e-7, so a few ties (measured 1 % of the
    # upsampled values, 2.7 % of the probabilities) go the other way, by one step. All else is the same.
    difference = np.abs(int8_found - _onnxruntime(int8_model, images))
    assert np.mean(difference < 1e-5) > 0.95 and difference.max() < 0.02
    # The rounding is what it computes: on average it is 25 times nearer the file than the float network is
    # (measured 1.3e-4 against 3.1e-3).
    assert difference.mean() < 0.1 * np.abs(int8_found - float_found).mean()


def test_float_weights_written_back_unchanged_give_the_quantised_files_own_integers(networks):
    float_model, int8_model = networks
    written = write_weights(int8_model, QdqGraph(int8_model, source_weights(int8_model, float_model)))
    before = {tensor.name: numpy_helper.to_array(tensor) for tensor in int8_model.graph.initializer}
    after = {tensor.name: numpy_helper.to_array(tensor) for tensor in written.graph.initializer}
    assert before.keys() == after.keys()
    for name, value in before.items():
        # Weights and scales exactly; int32 biases to within their rounding (the quantiser's float arithmetic).
        tolerance = 1 if value.dtype == np.int32 else 0
        assert after[name].dtype == value.dtype
        np.testing.assert_allclose(after[name].astype(np.float64), value.astype(np.float64), atol=tolerance, rtol=0)


def test_an_operator_it_does_not_compute_is_refused_by_name(networks):
    float_model, _ = networks
    model = onnx.ModelProto()
    model.CopyFrom(float_model)
    model.graph.node[1].op_type = "LeakyRelu"
    with pytest.raises(UnsupportedNodeError, match="stem_relu: operator LeakyRelu"):
        QdqGraph(model)


def test_weights_quantised_along_another_axis_than_their_output_channels_are_refused(networks):
    _, quantized = networks
    model = onnx.ModelProto()
    model.CopyFrom(quantized)
    int8 = {tensor.name for tensor in model.graph.initializer if tensor.data_type == TensorProto.INT8}
    weight = next(node for node in model.graph.node if node.op_type == "DequantizeLinear" and node.input[0] in int8)
    weight.attribute.append(helper.make_attribute("axis", 1))
    del weight.attribute[:-1]
    with pytest.raises(UnsupportedNodeError, match="along another axis than 0"):
        QdqGraph(model)


def test_the_shipped_int8_detnet_in_torch_reads_crops_as_the_capture_does(sample_crops):
    model = onnx.load(asset_path(DETNET_INT8_MODEL))
    crops = sample_crops.astype(np.float32)
    with torch.no_grad():
        found = QdqGraph(model)(torch.from_numpy(crops))
    expected = DetNetRunner(asset_path(DETNET_INT8_MODEL))(sample_crops)
    # A rounding tie decided the other way moves a joint by up to a heatmap cell, and DetNet's int8 joints are that
    # sensitive: measured 0.46 px (onnxruntime's fused kernels and its reference ones differ by 0.7 px on renders).
    distance = np.linalg.norm(found["uv"].numpy() - expected.uv, axis=-1).mean()
    # On average the confidences agree: the runner keeps the file's float convolutions float, as the graph does
    # (with onnxruntime's WeightBiasQuantization they run int8: measured 0.0003, and 0.021 with it).
    shift = float(found["confidence"].numpy().mean() - expected.confidence.mean())
    assert distance < 1.5 and abs(shift) < 0.005


def test_a_fine_tune_brings_the_int8_joints_to_the_float_models_on_other_crops(tmp_path, sample_crops):
    source, plain, tuned = asset_path(DETNET_MODEL), tmp_path / "plain.onnx", tmp_path / "tuned.onnx"
    trained, held_out = sample_crops[::2], sample_crops[1::2]

    def batch_of_step(step: int) -> np.ndarray:
        return trained[3 * (step % 3) : 3 * (step % 3) + 3].astype(np.float32)

    settings = FineTuneSettings(steps=9, learning_rate=3e-5, log_every=3)
    quantize_detnet(source, plain, trained, {"crops": "sample"})
    quantize_detnet(
        source,
        tuned,
        trained,
        {"crops": "sample"},
        fine_tune_batches=batch_of_step,
        fine_tune_settings=settings,
        fine_tune_checkpoint=tmp_path / "fine_tune.pt",
    )
    method = json.loads(DetNetRunner(tuned).session.get_modelmeta().custom_metadata_map["quantization"])
    assert method["fine_tune"].startswith("quantisation-aware") and "9 batches" in method["fine_tune"]
    expected = DetNetRunner(source)(held_out)
    uv = {
        path: np.linalg.norm(DetNetRunner(path)(held_out).uv - expected.uv, axis=-1).mean() for path in (plain, tuned)
    }
    # Measured on the crops between those trained on: 2.82 → 2.40 px (at 1e-5, 2.77 px: too few steps to show).
    assert uv[tuned] < 0.9 * uv[plain]
    assert torch.load(tmp_path / "fine_tune.pt", weights_only=True)["step"] == 9


def test_a_stopped_fine_tune_resumes_as_the_run_that_was_not_stopped_and_refuses_other_settings(tmp_path, sample_crops):
    source, plain = asset_path(DETNET_MODEL), tmp_path / "plain.onnx"
    quantize_detnet(source, plain, sample_crops[::2], {"crops": "sample"})
    quantized, float_model = onnx.load(plain), onnx.load(source)
    crops = sample_crops.astype(np.float32)
    settings = FineTuneSettings(steps=4, learning_rate=1e-5, log_every=2)

    def batch_of_step(step: int) -> np.ndarray:
        return crops[2 * step : 2 * step + 2]

    class StoppedError(Exception):
        """The run stopped, as a killed one would, after its checkpoint at step 2."""

    def stopped_at_step_2(step: int) -> np.ndarray:
        if step == 2:
            raise StoppedError
        return batch_of_step(step)

    whole = fine_tune(quantized, float_model, batch_of_step, settings)
    checkpoint = tmp_path / "runs" / "fine_tune.pt"  # its folder made by the run
    with pytest.raises(StoppedError):
        fine_tune(quantized, float_model, stopped_at_step_2, settings, checkpoint, data={"crops": "sample"})
    assert torch.load(checkpoint, weights_only=True)["step"] == 2
    faster = dataclasses.replace(settings, learning_rate=2e-5)
    with pytest.raises(ValueError, match="'learning_rate' was 1e-05, now 2e-05"):
        fine_tune(quantized, float_model, batch_of_step, faster, checkpoint, data={"crops": "sample"})
    with pytest.raises(ValueError, match="'data'"):
        fine_tune(quantized, float_model, batch_of_step, settings, checkpoint, data={"crops": "other"})
    resumed = fine_tune(quantized, float_model, batch_of_step, settings, checkpoint, data={"crops": "sample"})
    for name, weight in whole.state_dict().items():
        assert torch.equal(resumed.state_dict()[name], weight), name
