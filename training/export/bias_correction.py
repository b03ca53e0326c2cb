"""Empirical bias correction of a quantised ONNX model: each convolution's bias moved by its mean error.

Static quantisation's rounding does not average out per output channel: a channel whose weights all round the same
way, or whose input lost its small values to the activation's step, comes out shifted on every pixel, and the
shifts add up along the network (the first int8 DetNet's joints: 2.5 px from the float model's on held-out renders,
its confidences 0.015 lower). Bias correction (Nagel et al., "Data-Free Quantization Through Weight Equalization and
Bias Correction", ICCV 2019, the empirical variant) measures each channel's shift on calibration images and takes it
off the channel's bias:

- a convolution's error is the mean over the images and the map of its output channel in the quantised model minus
  that in the float one, before its activation;
- the convolutions are corrected one at a time in graph order, each measured with those before it corrected. Taken
  all at once, each would also undo the errors its inputs no longer have (measured on DetNet: 2.7 → 22 px);
- a convolution whose output a ``Sigmoid`` reads (DetNet's heatmaps) is corrected on its channels' peak instead:
  the peak is the joint's confidence, which the capture thresholds, and the mean is set by the background cells
  (matched on the mean, DetNet's confidences fell 0.1 below the float model's).

A quantised bias is an int32 tensor dequantised with the scale ``input scale × weight scale`` per channel: it moves
by the error over that scale, rounded. A float bias moves by the error.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import onnx
import onnxruntime as ort
from onnx import numpy_helper

from addon.inference.runners import DISABLED_OPTIMIZERS

from .qdq_graph import tensor_producers

BATCH = 16
"""Images per onnxruntime call while measuring."""
PASS_THROUGH = frozenset({"QuantizeLinear", "DequantizeLinear"})


def correct_biases(quantized: onnx.ModelProto, source: onnx.ModelProto, images: np.ndarray) -> int:
    """Correct the biases of ``quantized``'s convolutions in place (module docstring); returns how many.

    Args:
        quantized: the QDQ model, its convolutions named as ``source``'s.
        source: the float model it was quantised from.
        images: calibration inputs for the models' one input, ``(N, ...)`` as it takes them.

    Raises:
        ValueError: a convolution of ``quantized`` with a bias has no namesake in ``source``, or its bias is not a
            stored tensor (dequantised or not) of its own.
    """
    float_outputs = {node.name: node.output[0] for node in source.graph.node if node.op_type == "Conv"}
    convs = [node for node in quantized.graph.node if node.op_type == "Conv" and len(node.input) > 2]
    missing = [node.name for node in convs if node.name not in float_outputs]
    if missing:
        raise ValueError(f"convolutions missing from the float model: {', '.join(missing)}")
    peaked = _read_by_sigmoid(quantized)
    float_statistics = _statistics(source, [(float_outputs[node.name], node.name in peaked) for node in convs], images)
    for node, expected in zip(convs, float_statistics, strict=True):
        (found,) = _statistics(quantized, [(node.output[0], node.name in peaked)], images)
        _move_bias(quantized, node, found - expected)
    return len(convs)


def _read_by_sigmoid(model: onnx.ModelProto) -> set[str]:
    """Names of the convolutions whose output a ``Sigmoid`` reads, directly or through Quantize/Dequantize nodes."""
    producers = tensor_producers(model.graph)
    read: set[str] = set()
    for node in model.graph.node:
        if node.op_type != "Sigmoid":
            continue
        upstream = producers.get(node.input[0])
        while upstream is not None and upstream.op_type in PASS_THROUGH:
            upstream = producers.get(upstream.input[0])
        if upstream is not None and upstream.op_type == "Conv":
            read.add(upstream.name)
    return read


def _statistics(model: onnx.ModelProto, tensors: Sequence[tuple[str, bool]], images: np.ndarray) -> list[np.ndarray]:
    """Per ``(name, peak)`` of ``tensors``, the ``(C,)`` float64 mean over ``images`` of each channel of that
    ``(N, C, H, W)`` tensor: its mean over the map, or its peak where ``peak``."""
    exposed = onnx.ModelProto()
    exposed.CopyFrom(model)
    del exposed.graph.output[:]
    exposed.graph.output.extend(onnx.ValueInfoProto(name=name) for name, _ in tensors)
    options = ort.SessionOptions()
    options.log_severity_level = 3
    session = ort.InferenceSession(
        exposed.SerializeToString(),
        options,
        providers=["CPUExecutionProvider"],
        disabled_optimizers=list(DISABLED_OPTIMIZERS),  # as the capture runs it
    )
    input_name = session.get_inputs()[0].name
    reducers = [np.max if peak else np.mean for _, peak in tensors]
    totals = [np.float64(0.0)] * len(tensors)
    for start in range(0, len(images), BATCH):
        outputs = session.run(None, {input_name: images[start : start + BATCH]})
        for k, (reduce, maps) in enumerate(zip(reducers, outputs, strict=True)):
            totals[k] = totals[k] + reduce(maps.astype(np.float64), axis=(2, 3)).sum(axis=0)
    return [np.asarray(total) / len(images) for total in totals]


def _move_bias(model: onnx.ModelProto, conv: onnx.NodeProto, error: np.ndarray) -> None:
    """Take ``error`` (``(C,)``, output units) off ``conv``'s bias, quantised or float (module docstring)."""
    producers = tensor_producers(model.graph)
    initializers = {tensor.name: tensor for tensor in model.graph.initializer}
    dequantize = producers.get(conv.input[2])
    if dequantize is not None and dequantize.op_type != "DequantizeLinear":
        raise ValueError(f"{conv.name}'s bias is computed by a {dequantize.op_type} node, not stored")
    name = dequantize.input[0] if dequantize is not None else conv.input[2]
    readers = [node.name for node in model.graph.node if name in node.input]
    if len(readers) != 1:
        raise ValueError(f"{conv.name}'s bias {name} is read by {len(readers)} nodes")
    bias = numpy_helper.to_array(initializers[name])
    if dequantize is None:
        moved = (bias.astype(np.float64) - error).astype(bias.dtype)
    else:
        scale = numpy_helper.to_array(initializers[dequantize.input[1]]).astype(np.float64)
        moved = (bias.astype(np.int64) - np.round(error / scale).astype(np.int64)).astype(bias.dtype)
    initializers[name].CopyFrom(numpy_helper.from_array(moved, name))
