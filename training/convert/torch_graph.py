"""A ``GraphSpec`` run by torch: every op of the TFLite graph as a torch op, weights as trainable parameters.

Inside, 4-D tensors are NCHW (torch's layout): a graph input is turned from TFLite's NHWC once, ops whose options
name NHWC axes (concatenation, mean, pad, reshape) map them, and ``forward`` returns 4-D graph outputs as NHWC
again. TFLite's ``SAME`` padding puts the odd pixel after (below, right), unlike torch's symmetric padding, so
every convolution and pool pads explicitly first. Weights go from TFLite's layouts (convolution ``[O, kh, kw, I]``,
depthwise ``[1, kh, kw, C·m]``, fully connected ``[O, I]``) into torch's (``[O, I, kh, kw]``, ``[C·m, 1, kh, kw]``).

``run`` evaluates only what the wanted tensors need, from any fed tensors (an image, or an intermediate feature
computed earlier, say under ``torch.no_grad``), which is how a trunk is cut or partly frozen.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (torch's own idiom)
from torch import nn

from .tflite_graph import GraphSpec, OpSpec

_NHWC_TO_NCHW_AXIS = {0: 0, 1: 2, 2: 3, 3: 1}


def _same_padding(size: int, kernel: int, stride: int, dilation: int) -> tuple[int, int]:
    """TFLite's SAME padding of one axis: (before, after), the odd pixel after."""
    out = math.ceil(size / stride)
    total = max((out - 1) * stride + (kernel - 1) * dilation + 1 - size, 0)
    return total // 2, total - total // 2


def _activate(x: torch.Tensor, activation: str) -> torch.Tensor:
    if activation == "relu":
        return F.relu(x)
    if activation == "relu6":
        return F.relu6(x)
    return x


class TfliteModule(nn.Module):
    """The ops of ``spec`` as a torch module (module docstring); ``constants`` (by tensor id, TFLite layouts)
    fill the weights, else they start at zero (to be loaded from a ``state_dict``)."""

    def __init__(self, spec: GraphSpec, constants: Mapping[int, np.ndarray] | None = None) -> None:
        super().__init__()
        self.spec = spec
        self.layers = nn.ModuleDict()
        self.slopes = nn.ParameterDict()
        weights: dict[int, list[int]] = {}
        for k, op in enumerate(spec.ops):
            if op.kind in ("CONV_2D", "DEPTHWISE_CONV_2D", "FULLY_CONNECTED"):
                self.layers[str(k)] = self._layer(op)
            elif op.kind == "PRELU":
                self.slopes[str(k)] = nn.Parameter(torch.zeros(int(np.prod(spec.shapes[op.inputs[1]]))))
            else:
                continue
            for i in op.inputs[1:]:
                weights.setdefault(i, []).append(k)
        self._weight_ops = weights
        """Constant id → the ops whose weights it holds (TFLite shares equal constants, a zero bias say)."""
        others = [i for i in spec.constant_ids if i not in weights]
        for i in others:
            self.register_buffer(f"constant_{i}", torch.zeros(spec.shapes[i]))
        if constants is not None:
            self.load_tflite_constants(constants)

    def _layer(self, op: OpSpec) -> nn.Module:
        shape = self.spec.shapes
        has_bias = len(op.inputs) > 2
        if op.kind == "FULLY_CONNECTED":
            out_features, in_features = shape[op.inputs[1]]
            return nn.Linear(in_features, out_features, bias=has_bias)
        kernel = shape[op.inputs[1]][1:3]
        stride, dilation = tuple(op.options["stride"]), tuple(op.options["dilation"])
        if op.kind == "CONV_2D":
            out_channels, in_channels, groups = shape[op.inputs[1]][0], shape[op.inputs[1]][3], 1
        else:
            in_channels = groups = shape[op.inputs[0]][3]
            out_channels = shape[op.inputs[1]][3]
        return nn.Conv2d(in_channels, out_channels, kernel, stride, 0, dilation, groups, has_bias)

    @torch.no_grad()
    def load_tflite_constants(self, constants: Mapping[int, np.ndarray]) -> None:
        """Copy TFLite-layout constants (float32 by tensor id) into the parameters and buffers."""
        for i in self.spec.constant_ids:
            value = torch.from_numpy(np.ascontiguousarray(constants[i], dtype=np.float32))
            if i not in self._weight_ops:
                getattr(self, f"constant_{i}").copy_(value)
                continue
            for k in self._weight_ops[i]:
                self._load_weight(k, i, value)

    def _load_weight(self, k: int, i: int, value: torch.Tensor) -> None:
        """Constant ``i`` (TFLite layout) into op ``k``'s parameter."""
        op = self.spec.ops[k]
        if op.kind == "PRELU":
            self.slopes[str(k)].copy_(value.reshape(-1))
            return
        layer = self.layers[str(k)]
        if i != op.inputs[1]:
            layer.bias.copy_(value)
        elif op.kind == "FULLY_CONNECTED":
            layer.weight.copy_(value)
        elif op.kind == "CONV_2D":
            layer.weight.copy_(value.permute(0, 3, 1, 2))
        else:
            layer.weight.copy_(value.permute(3, 0, 1, 2))

    def forward(self, *images: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The graph's inputs as TFLite takes them (NHWC float) → its outputs, 4-D ones NHWC."""
        found = self.run(dict(zip(self.spec.inputs, images, strict=True)), self.spec.outputs, nhwc_inputs=True)
        return tuple(
            found[i].permute(0, 2, 3, 1) if len(self.spec.shapes[i]) == 4 else found[i] for i in self.spec.outputs
        )

    def run(
        self, feeds: Mapping[int, torch.Tensor], wanted: Sequence[int], nhwc_inputs: bool = False
    ) -> dict[int, torch.Tensor]:
        """The ``wanted`` tensors (by id; 4-D ones NCHW) from ``feeds`` (by id; NCHW, or NHWC for 4-D feeds with
        ``nhwc_inputs``): ops run in graph order while some wanted tensor is missing, each once its inputs exist."""
        values: dict[int, torch.Tensor] = {}
        for i, value in feeds.items():
            values[i] = value.permute(0, 3, 1, 2) if nhwc_inputs and value.dim() == 4 else value
        for i in self.spec.constant_ids:
            if i not in self._weight_ops:
                values[i] = getattr(self, f"constant_{i}")
        missing = [i for i in wanted if i not in values]
        for k, op in enumerate(self.spec.ops):
            if not missing:
                break
            if any(i in values for i in op.outputs) or not all(i in values or i in self._weight_ops for i in op.inputs):
                continue
            values[op.outputs[0]] = self._run_op(k, op, values)
            missing = [i for i in missing if i not in values]
        if missing:
            names = ", ".join(self.spec.names[i] for i in missing)
            raise KeyError(f"cannot compute {names} from the fed tensors")
        return {i: values[i] for i in wanted}

    def _run_op(self, k: int, op: OpSpec, values: Mapping[int, torch.Tensor]) -> torch.Tensor:
        x = values[op.inputs[0]]
        o = op.options
        kind = op.kind
        if kind in ("CONV_2D", "DEPTHWISE_CONV_2D"):
            layer = self.layers[str(k)]
            if o["padding"] == "same":
                (top, bottom), (left, right) = (
                    _same_padding(x.shape[axis], layer.kernel_size[j], layer.stride[j], layer.dilation[j])
                    for j, axis in enumerate((2, 3))
                )
                x = F.pad(x, (left, right, top, bottom))
            return _activate(layer(x), o["activation"])
        if kind == "FULLY_CONNECTED":
            if x.dim() == 4:
                x = x.permute(0, 2, 3, 1).flatten(1)
            return _activate(self.layers[str(k)](x), o["activation"])
        if kind == "MAX_POOL_2D":
            (kh, kw), (sh, sw) = o["filter"], o["stride"]
            if o["padding"] == "same":
                top, bottom = _same_padding(x.shape[2], kh, sh, 1)
                left, right = _same_padding(x.shape[3], kw, sw, 1)
                x = F.pad(x, (left, right, top, bottom), value=float("-inf"))
            return _activate(F.max_pool2d(x, (kh, kw), (sh, sw)), o["activation"])
        if kind == "ADD":
            return _activate(x + values[op.inputs[1]], o["activation"])
        if kind == "PRELU":
            slope = self.slopes[str(k)]
            slope = slope.view(1, -1, 1, 1) if x.dim() == 4 else slope
            return torch.where(x >= 0, x, x * slope)
        if kind == "LOGISTIC":
            return torch.sigmoid(x)
        if kind == "CONCATENATION":
            axis = o["axis"] % x.dim()
            axis = _NHWC_TO_NCHW_AXIS[axis] if x.dim() == 4 else axis
            return _activate(torch.cat([values[i] for i in op.inputs], dim=axis), o["activation"])
        if kind == "RESIZE_BILINEAR":
            if o["align_corners"] or not o["half_pixel_centers"]:
                raise ValueError(f"op {k}: only half-pixel-centre bilinear resizing is converted")
            return F.interpolate(x, size=tuple(o["size"]), mode="bilinear", align_corners=False)
        if kind == "MEAN":
            axes = [a % x.dim() for a in o["axes"]]
            axes = [_NHWC_TO_NCHW_AXIS[a] for a in axes] if x.dim() == 4 else axes
            return x.mean(dim=axes, keepdim=bool(o["keep_dims"]))
        if kind == "PAD":
            (_, _), (top, bottom), (left, right), (before, after) = o["paddings"]
            return F.pad(x, (left, right, top, bottom, before, after))
        if kind == "RESHAPE":
            if x.dim() == 4:
                x = x.permute(0, 2, 3, 1)
            y = x.reshape(x.shape[0], *o["shape"][1:])
            return y.permute(0, 3, 1, 2) if y.dim() == 4 else y
        raise ValueError(f"op {k}: {kind} is not converted")
