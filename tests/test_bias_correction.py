"""Bias correction: a quantised network's per-channel shifts against its float model come off its biases."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from tests.qdq_models import blurred_images, quantised
from training.export.bias_correction import correct_biases

CONVS = ("stem", "depthwise", "heatmaps")


def _float_network(path: Path) -> Path:
    """A 3 → 8 → 8 (depthwise) → 4 convolution stack with ReLUs and a sigmoid on ``heatmaps``, ``(N, 3, 24, 24)``."""
    rng = np.random.default_rng(0)
    weights = {
        "stem": rng.normal(0.0, 0.4, (8, 3, 3, 3)),
        "depthwise": rng.normal(0.0, 0.5, (8, 1, 3, 3)),
        "heatmaps": rng.normal(0.0, 0.5, (4, 8, 1, 1)),
    }
    initializers, nodes, previous = [], [], "images"
    for name in CONVS:
        w = weights[name]
        initializers += [
            numpy_helper.from_array(w.astype(np.float32), f"{name}_w"),
            numpy_helper.from_array(rng.normal(0.0, 0.1, len(w)).astype(np.float32), f"{name}_b"),
        ]
        attributes = {"pads": [1, 1, 1, 1], "group": 8} if name == "depthwise" else {"pads": [w.shape[2] // 2] * 4}
        nodes.append(helper.make_node("Conv", [previous, f"{name}_w", f"{name}_b"], [name], name=name, **attributes))
        if name != "heatmaps":
            nodes.append(helper.make_node("Relu", [name], [f"{name}_relu"], name=f"{name}_relu"))
            previous = f"{name}_relu"
    nodes.append(helper.make_node("Sigmoid", ["heatmaps"], ["probabilities"], name="sigmoid"))
    graph = helper.make_graph(
        nodes,
        "stack",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, ["N", 3, 24, 24])],
        [helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, ["N", 4, 24, 24])],
        initializers,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.save(model, path)
    return path


def _shifts(model: onnx.ModelProto, reference: onnx.ModelProto, images: np.ndarray) -> dict[str, np.ndarray]:
    """Per convolution, ``(C,)``: the mean over ``images`` of each channel's mean (``heatmaps``: peak) in ``model``
    minus that in ``reference``."""

    def outputs(network: onnx.ModelProto) -> dict[str, np.ndarray]:
        exposed = onnx.ModelProto()
        exposed.CopyFrom(network)
        del exposed.graph.output[:]
        names = {node.name: node.output[0] for node in network.graph.node if node.op_type == "Conv"}
        exposed.graph.output.extend(onnx.ValueInfoProto(name=names[conv]) for conv in CONVS)
        session = ort.InferenceSession(exposed.SerializeToString(), providers=["CPUExecutionProvider"])
        return dict(zip(CONVS, session.run(None, {"images": images}), strict=True))

    found, expected = outputs(model), outputs(reference)
    reduce = {conv: np.max if conv == "heatmaps" else np.mean for conv in CONVS}
    return {
        conv: reduce[conv](found[conv], axis=(2, 3)).mean(0) - reduce[conv](expected[conv], axis=(2, 3)).mean(0)
        for conv in CONVS
    }


@pytest.fixture(scope="module")
def networks(tmp_path_factory) -> tuple[onnx.ModelProto, onnx.ModelProto, np.ndarray]:
    folder = tmp_path_factory.mktemp("bias")
    calibration = blurred_images(64, 24, seed=1)
    source = _float_network(folder / "float.onnx")
    # ``heatmaps`` kept float: its bias stays a float tensor, as those of DetNet's float tail do.
    int8 = quantised(source, folder / "int8.onnx", calibration, float_nodes=("heatmaps", "sigmoid"))
    return onnx.load(source), int8, calibration


def test_the_corrected_network_has_no_shift_left_on_its_calibration_images(networks):
    reference, quantised, calibration = networks
    before = _shifts(quantised, reference, calibration)
    corrected = onnx.ModelProto()
    corrected.CopyFrom(quantised)
    assert correct_biases(corrected, reference, calibration) == 3
    after = _shifts(corrected, reference, calibration)
    for conv in CONVS:
        # What is left is the bias's own rounding (a step of input scale × weight scale) and, for the peak, which
        # cell peaks.
        assert np.abs(after[conv]).max() < 0.1 * np.abs(before[conv]).max(), conv
        assert np.abs(before[conv]).max() > 1e-3, conv  # there was a shift to take off


def test_the_correction_holds_on_other_images_and_brings_the_peak_probability_closer(networks):
    reference, quantised, calibration = networks
    corrected = onnx.ModelProto()
    corrected.CopyFrom(quantised)
    correct_biases(corrected, reference, calibration)
    held_out = blurred_images(64, 24, seed=2)
    before, after = _shifts(quantised, reference, held_out), _shifts(corrected, reference, held_out)
    for conv in CONVS:
        assert np.abs(after[conv]).mean() < 0.5 * np.abs(before[conv]).mean(), conv

    def peaks(network: onnx.ModelProto) -> np.ndarray:
        """``(N, 4)``: each image's peak probability per channel (DetNet's joint confidence)."""
        session = ort.InferenceSession(network.SerializeToString(), providers=["CPUExecutionProvider"])
        return session.run(None, {"images": held_out})[0].max(axis=(2, 3))

    expected = peaks(reference)
    assert abs((peaks(corrected) - expected).mean()) < 0.5 * abs((peaks(quantised) - expected).mean())


def test_a_convolution_the_float_model_lacks_is_refused(networks):
    reference, quantised, calibration = networks
    renamed = onnx.ModelProto()
    renamed.CopyFrom(quantised)
    next(node for node in renamed.graph.node if node.name == "depthwise").name = "other"
    with pytest.raises(ValueError, match="missing from the float model: other"):
        correct_biases(renamed, reference, calibration)
