"""The int8 DetNet: quantised from the shipped float file, it keeps its contract and reads the sample as it does."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import onnx
import pytest

from addon.core.assets import DETNET_INT8_MODEL, DETNET_MODEL, asset_path
from addon.inference.runners import DetNetRunner
from training.export.quantize_detnet import QuantizationParityError, quantize_detnet


def _node_types(path) -> set[str]:
    return {node.op_type for node in onnx.load(path).graph.node}


def _readers_of_quantised_sigmoids(path) -> tuple[list[str], list[str]]:
    """The op types of the nodes that read a ``Sigmoid``'s output through a Quantize → Dequantize pair, and of those
    that read it float."""
    nodes = onnx.load(path).graph.node
    sigmoids = {output for node in nodes if node.op_type == "Sigmoid" for output in node.output}
    quantised = {node.output[0] for node in nodes if node.op_type == "QuantizeLinear" and node.input[0] in sigmoids}
    dequantised = {
        node.output[0] for node in nodes if node.op_type == "DequantizeLinear" and node.input[0] in quantised
    }
    through_pair = sorted(node.op_type for node in nodes if dequantised.intersection(node.input))
    readers = [node for node in nodes if node.op_type != "QuantizeLinear" and sigmoids.intersection(node.input)]
    return through_pair, sorted(node.op_type for node in readers)


def _check_float_probabilities(path) -> None:
    """The heatmaps reach the delta head's quantised convolution quantised, and the read-out float; so do presence and
    handedness, which nothing quantised reads."""
    through_pair, direct = _readers_of_quantised_sigmoids(path)
    assert through_pair == ["Concat"]
    assert "Concat" not in direct and len(direct) >= 3


def test_the_quantised_detnet_keeps_the_contract_and_the_float_models_joints(tmp_path, sample_crops):
    source, out = asset_path(DETNET_MODEL), tmp_path / "detnet_int8.onnx"
    distance = quantize_detnet(source, out, sample_crops, {"crops": "sample"})
    float_model, int8_model = DetNetRunner(source), DetNetRunner(out)  # the runner checks the contract
    metadata = int8_model.session.get_modelmeta().custom_metadata_map
    source_metadata = float_model.session.get_modelmeta().custom_metadata_map
    assert {key: metadata[key] for key in source_metadata} == source_metadata
    quantization = json.loads(metadata["quantization"])
    assert quantization["calibration"] == {"crops": "sample"} and len(quantization["source_sha256"]) == 64
    assert {"QuantizeLinear", "DequantizeLinear"} <= _node_types(out) and out.stat().st_size < source.stat().st_size / 2
    _check_float_probabilities(out)
    found, expected = int8_model(sample_crops), float_model(sample_crops)
    uv_distance = np.linalg.norm(found.uv - expected.uv, axis=-1)
    # Measured 2.3 px on these 224 px crops (PCK@0.1 allows 18 px).
    assert uv_distance.mean() == pytest.approx(distance, abs=1e-4) and distance < 3.0
    # The sigmoids stay float: confidences are not in steps of 1/255, and none is 0.
    assert np.all(found.confidence > 0.0) and not np.allclose(found.confidence * 255, np.round(found.confidence * 255))
    # The heads' answers move a little per crop (shipped file: handedness 0.07 on average) and stay put on average.
    for head in ("handedness", "presence"):
        assert abs(getattr(found, head).mean() - getattr(expected, head).mean()) < 0.1


def test_bias_correction_brings_the_int8_joints_and_confidences_to_the_float_models_on_other_crops(
    tmp_path, sample_crops
):
    source, plain, corrected = asset_path(DETNET_MODEL), tmp_path / "plain.onnx", tmp_path / "corrected.onnx"
    calibration, held_out = sample_crops[::2], sample_crops[1::2]
    quantize_detnet(source, plain, calibration, {"crops": "sample"})
    quantize_detnet(source, corrected, calibration, {"crops": "sample"}, correction_crops=calibration)
    methods = [
        json.loads(DetNetRunner(path).session.get_modelmeta().custom_metadata_map["quantization"])
        for path in (plain, corrected)
    ]
    assert "bias_correction" not in methods[0] and methods[1]["bias_correction"].endswith("; 9 crops")
    expected = DetNetRunner(source)(held_out)
    found = {path: DetNetRunner(path)(held_out) for path in (plain, corrected)}
    uv = {path: np.linalg.norm(found[path].uv - expected.uv, axis=-1).mean() for path in found}
    shift = {path: abs(float((found[path].confidence - expected.confidence).mean())) for path in found}
    # Measured: 2.6 → 1.6 px, and confidences 0.033 below the float model's → 0.002 above.
    assert uv[corrected] < 0.8 * uv[plain]
    assert shift[corrected] < 0.3 * shift[plain]


def test_a_quantisation_beyond_its_tolerance_writes_nothing(tmp_path, sample_crops):
    out = tmp_path / "detnet_int8.onnx"
    with pytest.raises(QuantizationParityError, match="px from"):
        quantize_detnet(asset_path(DETNET_MODEL), out, sample_crops[:4], {"crops": "sample"}, tolerance_px=0.0)
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_the_shipped_int8_detnet_is_the_shipped_float_one_quantised():
    metadata = DetNetRunner(asset_path(DETNET_INT8_MODEL)).session.get_modelmeta().custom_metadata_map
    quantization = json.loads(metadata["quantization"])
    assert quantization["source_sha256"] == hashlib.sha256(asset_path(DETNET_MODEL).read_bytes()).hexdigest()
    assert quantization["calibration"]["samples"] == 128
    # As the model card's command makes it: bias-corrected on 256 crops, then fine-tuned for 800 batches.
    assert quantization["calibration"]["bias_correction"]["samples"] == 256
    assert "800 batches" in quantization["fine_tune"]
    _check_float_probabilities(asset_path(DETNET_INT8_MODEL))
