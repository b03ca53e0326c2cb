"""A quantised (QDQ) ONNX DetNet as a torch module that computes what onnxruntime computes and can be trained.

onnxruntime's QDQ format marks each quantised tensor by a ``QuantizeLinear → DequantizeLinear`` pair: activations
uint8 with a fixed scale and zero point each, weights int8 per output channel (scale ``max |w| / 127``, zero point
0), biases int32 at the scale of the convolution's input times its weight's. ``QdqGraph`` runs such a graph node by
node in torch with its weights as float parameters, each read through the rounding the file applies to it:

- an activation pair is ``torch.fake_quantize_per_tensor_affine`` with the file's scale and zero point (round half to
  even and clamp, as ``QuantizeLinear``; its gradient passes straight through inside the range);
- a weight's dequantisation is ``torch.fake_quantize_per_channel_affine`` of the parameter, at the scale its current
  values give (the rule onnxruntime's quantiser applies), so the weights learn under their own rounding;
- a bias is read as it is (its rounding, at ``10⁻⁵`` or finer of the activations' steps, is below the kernels').

``source_weights`` reads the float weights to start the parameters from out of the float file (the quantised file
holds them rounded); ``quantization_aware.write_weights`` writes the parameters back into the quantised file's int8
and int32 initialisers, at scales recomputed from them, the activations' scales untouched. Read-outs computed after
the maps are nodes like any other, so a loss can be taken on any named tensor of the graph (``forward(images,
names)``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np
import onnx
import torch
from onnx import numpy_helper
from torch import nn
from torch.nn import functional

WEIGHT_LEVELS = 127
"""A weight channel's scale is its largest magnitude over this (onnxruntime's symmetric int8 weights)."""

_TORCH_DTYPES = {
    onnx.TensorProto.FLOAT: torch.float32,
    onnx.TensorProto.INT64: torch.int64,
    onnx.TensorProto.INT32: torch.int32,
    onnx.TensorProto.BOOL: torch.bool,
}


class UnsupportedNodeError(ValueError):
    """The graph holds an operator, or a form of one, that ``QdqGraph`` does not compute."""


def _attributes(node: onnx.NodeProto) -> dict[str, Any]:
    return {attribute.name: onnx.helper.get_attribute_value(attribute) for attribute in node.attribute}


def _axes(value: torch.Tensor | None) -> list[int]:
    return [] if value is None else [int(axis) for axis in value.reshape(-1).tolist()]


def _reduce(function: Callable[..., torch.Tensor]) -> Callable[..., torch.Tensor]:
    def reduce(attributes: dict[str, Any], data: torch.Tensor, axes: torch.Tensor | None = None) -> torch.Tensor:
        dims = _axes(axes) or list(range(data.dim()))
        return function(data, dim=dims, keepdim=bool(attributes.get("keepdims", 1)))

    return reduce


def _conv(attributes: dict[str, Any], x: torch.Tensor, w: torch.Tensor, b: torch.Tensor | None = None) -> torch.Tensor:
    if attributes.get("auto_pad", b"NOTSET") not in (b"NOTSET", "NOTSET"):
        raise UnsupportedNodeError(f"Conv auto_pad {attributes['auto_pad']!r}")
    top, left, bottom, right = attributes.get("pads", [0, 0, 0, 0])
    if (top, left) != (bottom, right):
        x, padding = functional.pad(x, (left, right, top, bottom)), 0
    else:
        padding = (top, left)
    return functional.conv2d(
        x,
        w,
        b,
        attributes.get("strides", [1, 1]),
        padding,
        attributes.get("dilations", [1, 1]),
        attributes.get("group", 1),
    )


def _gemm(attributes: dict[str, Any], a: torch.Tensor, b: torch.Tensor, c: torch.Tensor | None = None) -> torch.Tensor:
    a = a.transpose(-1, -2) if attributes.get("transA", 0) else a
    b = b.transpose(-1, -2) if attributes.get("transB", 0) else b
    out = attributes.get("alpha", 1.0) * a @ b
    return out if c is None else out + attributes.get("beta", 1.0) * c


def _resize(
    attributes: dict[str, Any],
    x: torch.Tensor,
    roi: torch.Tensor | None,
    scales: torch.Tensor | None,
    sizes: torch.Tensor | None = None,
) -> torch.Tensor:
    form = (attributes.get("mode"), attributes.get("coordinate_transformation_mode"), attributes.get("antialias", 0))
    if form != (b"linear", b"half_pixel", 0) or scales is None or sizes is not None or x.dim() != 4:
        raise UnsupportedNodeError(f"Resize {form} with scales {scales}, sizes {sizes}")
    factors = scales.tolist()
    if factors[:2] != [1.0, 1.0]:
        raise UnsupportedNodeError(f"Resize scales {factors}")
    return functional.interpolate(x, scale_factor=tuple(factors[2:]), mode="bilinear", align_corners=False)


def _clip(
    _: dict[str, Any], x: torch.Tensor, low: torch.Tensor | None = None, high: torch.Tensor | None = None
) -> torch.Tensor:
    return torch.clamp(x, None if low is None else low.item(), None if high is None else high.item())


def _reshape(attributes: dict[str, Any], x: torch.Tensor, shape: torch.Tensor) -> torch.Tensor:
    target = [int(size) for size in shape.tolist()]
    if not attributes.get("allowzero", 0):
        target = [x.shape[axis] if size == 0 else size for axis, size in enumerate(target)]
    return x.reshape(target)


def _shape(attributes: dict[str, Any], x: torch.Tensor) -> torch.Tensor:
    sizes = list(x.shape)[attributes.get("start", 0) : attributes.get("end")]
    return torch.tensor(sizes, dtype=torch.int64)


def _unsqueeze(_: dict[str, Any], x: torch.Tensor, axes: torch.Tensor) -> torch.Tensor:
    for axis in sorted(axis % (x.dim() + len(_axes(axes))) for axis in _axes(axes)):
        x = x.unsqueeze(axis)
    return x


def _argmax(attributes: dict[str, Any], x: torch.Tensor) -> torch.Tensor:
    if attributes.get("select_last_index", 0):
        raise UnsupportedNodeError("ArgMax select_last_index")
    return torch.argmax(x, dim=attributes.get("axis", 0), keepdim=bool(attributes.get("keepdims", 1)))


def _cast(attributes: dict[str, Any], x: torch.Tensor) -> torch.Tensor:
    return x.to(_TORCH_DTYPES[attributes["to"]])


def _elementwise(function: Callable[..., torch.Tensor]) -> Callable[..., torch.Tensor]:
    return lambda _, *inputs: function(*inputs)


_OPERATORS: dict[str, Callable[..., torch.Tensor]] = {
    "Abs": _elementwise(torch.abs),
    "Add": _elementwise(torch.add),
    "And": _elementwise(torch.logical_and),
    "ArgMax": _argmax,
    "Cast": _cast,
    "Clip": _clip,
    "Concat": lambda attributes, *inputs: torch.cat(inputs, dim=attributes["axis"]),
    "Conv": _conv,
    "Div": _elementwise(lambda a, b: a / b if a.is_floating_point() else torch.div(a, b, rounding_mode="trunc")),
    "Expand": lambda _, x, shape: x * torch.ones([int(size) for size in shape.tolist()], dtype=x.dtype),
    "Floor": _elementwise(torch.floor),
    "Gemm": _gemm,
    "LessOrEqual": _elementwise(torch.le),
    "Min": _elementwise(lambda *inputs: torch.stack(torch.broadcast_tensors(*inputs)).amin(dim=0)),
    "Mul": _elementwise(torch.mul),
    "ReduceMax": _reduce(torch.amax),
    "ReduceMean": _reduce(torch.mean),
    "ReduceSum": _reduce(torch.sum),
    "Relu": _elementwise(torch.relu),
    "Reshape": _reshape,
    "Resize": _resize,
    "Shape": _shape,
    "Sigmoid": _elementwise(torch.sigmoid),
    "Sub": _elementwise(torch.sub),
    "Transpose": lambda attributes, x: x.permute(attributes["perm"]),
    "Unsqueeze": _unsqueeze,
}


def tensor_producers(graph: onnx.GraphProto) -> dict[str, onnx.NodeProto]:
    """Each tensor ``graph``'s nodes compute → the node that computes it."""
    return {output: node for node in graph.node for output in node.output}


def weight_channels_scale(weight: torch.Tensor) -> torch.Tensor:
    """Per output channel (axis 0) int8 scale of ``weight``: its largest magnitude / ``WEIGHT_LEVELS``, shape
    ``(C,)``; a channel of zeros gets scale 1 (its weights stay 0)."""
    magnitude = weight.detach().abs().reshape(len(weight), -1).amax(dim=1)
    return torch.where(magnitude > 0, magnitude / WEIGHT_LEVELS, torch.ones_like(magnitude))


class QdqGraph(nn.Module):
    """``model`` (an onnxruntime QDQ file, or a float one) computed in torch (module docstring).

    Args:
        model: the ONNX model; its ``Conv`` and ``Gemm`` weights and biases become parameters.
        float_weights: a ``Conv``'s or ``Gemm``'s weight or bias input name → the float array to start it from
            (``source_weights`` builds it from the float file); by default (and for what it leaves out) the quantised
            file's own values, dequantised.
    """

    def __init__(self, model: onnx.ModelProto, float_weights: Mapping[str, np.ndarray] | None = None) -> None:
        super().__init__()
        graph = model.graph
        self.nodes = list(graph.node)
        self.input_name = graph.input[0].name
        self.output_names = [output.name for output in graph.output]
        initialisers = {tensor.name: numpy_helper.to_array(tensor) for tensor in graph.initializer}
        producers = tensor_producers(graph)
        self.weight_dequantizers = {
            node.output[0]: node
            for node in self.nodes
            if node.op_type == "DequantizeLinear" and initialisers.get(node.input[0], np.zeros(0)).dtype == np.int8
        }
        self.bias_dequantizers = {
            node.output[0]
            for node in self.nodes
            if node.op_type == "DequantizeLinear" and initialisers.get(node.input[0], np.zeros(0)).dtype == np.int32
        }
        for node in self.nodes:
            if node.op_type not in _OPERATORS and node.op_type not in ("QuantizeLinear", "DequantizeLinear"):
                raise UnsupportedNodeError(f"node {node.name}: operator {node.op_type}")
        for node in self.weight_dequantizers.values():
            if initialisers[node.input[1]].ndim and _attributes(node).get("axis", 1) != 0:
                raise UnsupportedNodeError(f"node {node.name}: int8 weights per channel along another axis than 0")
        self.parameter_of: dict[str, str] = {}
        """A weight's or bias's tensor name → the name of its parameter in ``self.weights``."""
        self.weights = nn.ParameterDict()
        for node in self.nodes:
            if node.op_type not in ("Conv", "Gemm"):
                continue
            for name in node.input[1:]:
                producer = producers.get(name)
                source = producer.input[0] if producer is not None and producer.op_type == "DequantizeLinear" else name
                if source not in initialisers:
                    continue
                value = float_weights.get(name) if float_weights else None
                if value is None:
                    value = self._dequantized(producer, initialisers) if producer is not None else initialisers[name]
                key = f"p{len(self.weights)}"
                self.weights[key] = nn.Parameter(torch.from_numpy(np.array(value, dtype=np.float32)))
                self.parameter_of[name] = key
        self.constants = {
            name: torch.from_numpy(np.array(value)) for name, value in initialisers.items() if value.dtype != np.int8
        }

    @staticmethod
    def _dequantized(node: onnx.NodeProto, initialisers: Mapping[str, np.ndarray]) -> np.ndarray:
        values, scale = initialisers[node.input[0]].astype(np.float32), initialisers[node.input[1]]
        axis = _attributes(node).get("axis", 1)
        shape = [1] * values.ndim
        if scale.ndim:
            shape[axis] = -1
        return values * scale.reshape(shape)

    def forward(self, images: torch.Tensor, names: Iterable[str] = ()) -> dict[str, torch.Tensor]:
        """Run the graph on ``images`` (its input, as onnxruntime would take it) → the graph's outputs and each
        tensor of ``names``, by name."""
        wanted = set(self.output_names) | set(names)
        values: dict[str, torch.Tensor] = {self.input_name: images, "": None}  # type: ignore[dict-item]

        def value(name: str) -> torch.Tensor:
            if name in values:
                return values[name]
            if name in self.parameter_of:
                return self.weights[self.parameter_of[name]]
            return self.constants[name]

        for node in self.nodes:
            if node.op_type == "QuantizeLinear":
                values[node.output[0]] = self._activation(node, value)
            elif node.op_type == "DequantizeLinear":
                if node.output[0] in self.weight_dequantizers:
                    values[node.output[0]] = self._fake_quantized_weight(value(node.output[0]))
                elif node.output[0] in self.bias_dequantizers:
                    values[node.output[0]] = value(node.output[0])
                else:
                    values[node.output[0]] = values[node.input[0]]
            else:
                inputs = [value(name) if name else None for name in node.input]
                while inputs and inputs[-1] is None:
                    inputs.pop()
                values[node.output[0]] = _OPERATORS[node.op_type](_attributes(node), *inputs)
        return {name: values[name] for name in wanted}

    def _activation(self, node: onnx.NodeProto, value: Callable[[str], torch.Tensor]) -> torch.Tensor:
        scale, zero_point = value(node.input[1]), value(node.input[2])
        if zero_point.dtype != torch.uint8 or scale.dim() != 0:
            raise UnsupportedNodeError(f"{node.name}: activations other than uint8 per tensor")
        return torch.fake_quantize_per_tensor_affine(value(node.input[0]), float(scale), int(zero_point), 0, 255)

    @staticmethod
    def _fake_quantized_weight(weight: torch.Tensor) -> torch.Tensor:
        scale = weight_channels_scale(weight)
        zero_point = torch.zeros(len(scale), dtype=torch.int32)
        return torch.fake_quantize_per_channel_affine(weight, scale, zero_point, 0, -WEIGHT_LEVELS, WEIGHT_LEVELS)


def source_weights(quantized: onnx.ModelProto, source: onnx.ModelProto) -> dict[str, np.ndarray]:
    """The float values of ``quantized``'s ``Conv`` and ``Gemm`` weights, read from ``source`` (the float file it was
    quantised from; the quantiser keeps node names): weight input name in ``quantized`` → float array. Biases are
    left to the quantised file: rounded at a small fraction of an activation step, they are its float ones, or the
    ones a bias correction gave it."""
    initialisers = {tensor.name: numpy_helper.to_array(tensor) for tensor in source.graph.initializer}
    source_nodes = {node.name: node for node in source.graph.node}
    weights = {}
    for node in quantized.graph.node:
        if node.op_type not in ("Conv", "Gemm"):
            continue
        float_node = source_nodes.get(node.name)
        if float_node is None or float_node.op_type != node.op_type or float_node.input[1] not in initialisers:
            raise UnsupportedNodeError(f"node {node.name}: the float file has no {node.op_type} with a weight here")
        weights[node.input[1]] = initialisers[float_node.input[1]]
    return weights
