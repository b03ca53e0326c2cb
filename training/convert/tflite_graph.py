"""A TFLite flatbuffer as plain data: a ``GraphSpec`` (ops, tensor shapes, options; JSON-able) and its constants.

Only what MediaPipe's hand models use is read (``OP_KINDS``); any other op is refused by name. ``DEQUANTIZE`` ops
(fp16 weights stored for fp32 inference) are resolved here: their outputs become float32 constants, so the spec
holds only the ops that compute. Integer constants that parametrise an op (a reshape's shape, a mean's axes, a
pad's widths, a resize's size) go into that op's options; float constants (weights, biases, PReLU slopes) stay
tensors, returned beside the spec. Shapes and options keep TFLite's NHWC meaning; ``torch_graph`` maps them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

OP_KINDS = (
    "CONV_2D",
    "DEPTHWISE_CONV_2D",
    "ADD",
    "MAX_POOL_2D",
    "FULLY_CONNECTED",
    "RESHAPE",
    "CONCATENATION",
    "RESIZE_BILINEAR",
    "MEAN",
    "PAD",
    "PRELU",
    "LOGISTIC",
)
"""The ops a spec may hold (``DEQUANTIZE`` is folded away while reading)."""

ACTIVATIONS = {0: "none", 1: "relu", 3: "relu6"}
"""TFLite's fused activation codes that occur here (``ActivationFunctionType``)."""
PADDINGS = {0: "same", 1: "valid"}
_FLOAT_TYPES = {0: np.float32, 1: np.float16}
_INT_TYPES = {2: np.int32, 4: np.int64}


class TfliteGraphError(ValueError):
    """The flatbuffer holds something this reader does not convert."""


@dataclass(frozen=True)
class OpSpec:
    """One op: ``kind`` (of ``OP_KINDS``), tensor ids in and out (float inputs only), and its options."""

    kind: str
    inputs: tuple[int, ...]
    outputs: tuple[int, ...]
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class GraphSpec:
    """A graph's structure: ``names[i]``/``shapes[i]`` of tensor ``i`` (NHWC, batch 1), ops in execution order, the
    graph's input and output ids, and the ids of its float constants (weights, in ``constants``)."""

    names: tuple[str, ...]
    shapes: tuple[tuple[int, ...], ...]
    ops: tuple[OpSpec, ...]
    inputs: tuple[int, ...]
    outputs: tuple[int, ...]
    constant_ids: tuple[int, ...]

    def to_json(self) -> dict[str, Any]:
        """Plain lists and dicts (for a checkpoint), read back by ``from_json``."""
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> GraphSpec:
        ops = tuple(
            OpSpec(op["kind"], tuple(op["inputs"]), tuple(op["outputs"]), dict(op["options"])) for op in data["ops"]
        )
        shapes = tuple(tuple(shape) for shape in data["shapes"])
        ids = {key: tuple(data[key]) for key in ("inputs", "outputs", "constant_ids")}
        return cls(tuple(data["names"]), shapes, ops, **ids)

    def tensor(self, name: str) -> int:
        """The id of the tensor called ``name`` (the first part of TFLite's ``;``-joined fused names counts)."""
        for index, full in enumerate(self.names):
            if name in (full, full.split(";")[0]):
                return index
        raise KeyError(f"no tensor named {name!r} in the graph")


def read_tflite(data: bytes) -> tuple[GraphSpec, dict[int, np.ndarray]]:
    """Parse a ``.tflite`` file's bytes into its ``GraphSpec`` and float32 constants by tensor id.

    Raises:
        TfliteGraphError: more than one subgraph, an op outside ``OP_KINDS``, or an option this reader ignores
            set to something other than its default (a fused activation outside ``ACTIVATIONS``, say).
    """
    import tflite  # the flatbuffer schema; a training dependency only

    model = tflite.Model.GetRootAsModel(data, 0)
    if model.SubgraphsLength() != 1:
        raise TfliteGraphError(f"expected one subgraph, found {model.SubgraphsLength()}")
    graph = model.Subgraphs(0)
    codes = {value: name for name, value in vars(tflite.BuiltinOperator).items() if not name.startswith("_")}
    tensors = [graph.Tensors(i) for i in range(graph.TensorsLength())]
    names = tuple(t.Name().decode() for t in tensors)
    shapes = tuple(tuple(int(s) for s in t.ShapeAsNumpy()) if t.ShapeLength() else () for t in tensors)

    def stored(index: int) -> np.ndarray | None:
        tensor = tensors[index]
        raw = model.Buffers(tensor.Buffer()).DataAsNumpy()
        dtype = _FLOAT_TYPES.get(tensor.Type()) or _INT_TYPES.get(tensor.Type())
        if isinstance(raw, int) or dtype is None:
            return None
        return np.frombuffer(raw.tobytes(), dtype=dtype).reshape(shapes[index])

    constants: dict[int, np.ndarray] = {}
    integers: dict[int, np.ndarray] = {}
    for index, tensor in enumerate(tensors):
        value = stored(index)
        if value is not None and tensor.Type() in _FLOAT_TYPES:
            constants[index] = value.astype(np.float32)
        elif value is not None:
            integers[index] = value.astype(np.int64)

    ops: list[OpSpec] = []
    for k in range(graph.OperatorsLength()):
        op = graph.Operators(k)
        code = model.OperatorCodes(op.OpcodeIndex())
        kind = codes.get(max(code.BuiltinCode(), code.DeprecatedBuiltinCode()), "CUSTOM")
        inputs = [op.Inputs(i) for i in range(op.InputsLength())]
        outputs = tuple(op.Outputs(i) for i in range(op.OutputsLength()))
        if kind == "DEQUANTIZE":
            constants[outputs[0]] = constants.pop(inputs[0])
            continue
        if kind not in OP_KINDS:
            raise TfliteGraphError(f"op {k} is {kind}, which the converter does not handle")
        options = _options(tflite, kind, op, inputs, integers)
        float_inputs = tuple(i for i in inputs if i >= 0 and i not in integers)
        ops.append(OpSpec(kind, float_inputs, outputs, options))

    used = {i for op in ops for i in op.inputs}
    spec = GraphSpec(
        names=names,
        shapes=shapes,
        ops=tuple(ops),
        inputs=tuple(graph.Inputs(i) for i in range(graph.InputsLength())),
        outputs=tuple(graph.Outputs(i) for i in range(graph.OutputsLength())),
        constant_ids=tuple(sorted(i for i in constants if i in used)),
    )
    return spec, {i: constants[i] for i in spec.constant_ids}


def _options(tflite: Any, kind: str, op: Any, inputs: list[int], integers: dict[int, np.ndarray]) -> dict[str, Any]:
    """The options of one op as plain values (see the module docstring)."""
    table = op.BuiltinOptions()

    def builtin(cls: type) -> Any:
        value = cls()
        if table is not None:
            value.Init(table.Bytes, table.Pos)
        return value

    def activation(code: int) -> str:
        if code not in ACTIVATIONS:
            raise TfliteGraphError(f"{kind}: fused activation {code} is not handled")
        return ACTIVATIONS[code]

    if kind in ("CONV_2D", "DEPTHWISE_CONV_2D"):
        o = builtin(tflite.Conv2DOptions if kind == "CONV_2D" else tflite.DepthwiseConv2DOptions)
        return {
            "stride": [o.StrideH(), o.StrideW()],
            "dilation": [o.DilationHFactor(), o.DilationWFactor()],
            "padding": PADDINGS[o.Padding()],
            "activation": activation(o.FusedActivationFunction()),
        }
    if kind == "MAX_POOL_2D":
        o = builtin(tflite.Pool2DOptions)
        return {
            "filter": [o.FilterHeight(), o.FilterWidth()],
            "stride": [o.StrideH(), o.StrideW()],
            "padding": PADDINGS[o.Padding()],
            "activation": activation(o.FusedActivationFunction()),
        }
    if kind == "ADD":
        return {"activation": activation(builtin(tflite.AddOptions).FusedActivationFunction())}
    if kind == "FULLY_CONNECTED":
        return {"activation": activation(builtin(tflite.FullyConnectedOptions).FusedActivationFunction())}
    if kind == "CONCATENATION":
        o = builtin(tflite.ConcatenationOptions)
        return {"axis": o.Axis(), "activation": activation(o.FusedActivationFunction())}
    if kind == "RESIZE_BILINEAR":
        o = builtin(tflite.ResizeBilinearOptions)
        size = [int(s) for s in integers[inputs[1]]]
        return {"size": size, "align_corners": bool(o.AlignCorners()), "half_pixel_centers": bool(o.HalfPixelCenters())}
    if kind == "RESHAPE":
        return {"shape": [int(s) for s in integers[inputs[1]]]}
    if kind == "MEAN":
        return {
            "axes": [int(a) for a in np.atleast_1d(integers[inputs[1]])],
            "keep_dims": builtin(tflite.ReducerOptions).KeepDims(),
        }
    if kind == "PAD":
        return {"paddings": integers[inputs[1]].tolist()}
    return {}
