"""A training checkpoint rebuilt from an exported IKNet, so that a fine-tune can start from the shipped file.

The export folds each hidden layer's BatchNorm into the Linear before it (``W' = W·γ/√(σ² + ε)``, ``b'`` likewise),
as it folds DetNet's into its convolutions; ``training.export.onnx_import`` says how such a layer is unfolded so
that it computes ``W'·x + b'`` in evaluation and, on the calibration batch, in training too. Here, per hidden unit,
with ``y = W'·x`` over calibration features of mean ``m`` and variance ``v`` and a scale ``s > 0``::

    W = s·W',  bias = 0,  running mean = s·m,  running variance = s²·v,  γ = √(v + ε/s²),  β = b' + m

``s`` gives each row of ``W`` the norm ``nn.Linear``'s initialisation gives it on average (``√(1/3)``), so a
fine-tune's learning rate moves the weights as much as it would in a run from scratch. The output layer has no
BatchNorm and is copied. The optimiser's moments are not in the file: a run started from it warms up afresh.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime
import torch
from onnx import numpy_helper
from torch import nn

from ..models.iknet import IKNet, IKNetConfig
from .onnx_import import calibrate_unfolded, checkpoint_from_export

PARITY_TOLERANCE = 1e-4
"""The largest difference in rotations (quaternion components) between the rebuilt net and the file."""
INITIAL_ROW_NORM = math.sqrt(1.0 / 3.0)
"""The expected norm of a row of ``nn.Linear``'s default (Kaiming-uniform, a = √5) weights, whatever its width."""


def iknet_checkpoint_from_onnx(path: Path, calibration_features: torch.Tensor) -> dict[str, Any]:
    """The ``training.runs.loop`` checkpoint fields a fine-tune starts from, rebuilt from an exported IKNet.

    ``calibration_features`` are ``(N, 84, 3)`` IKNet inputs (a training batch, N of 256 or more) whose statistics
    become the BatchNorm statistics (module docstring). The result has the fields of
    ``onnx_import.checkpoint_from_export``. Raises ``ValueError`` naming the file when it is not a
    trained handmocap IKNet, its weights do not fit the model it names, or the rebuilt net's rotations on the
    calibration features differ from onnxruntime's on the file by more than ``PARITY_TOLERANCE``.
    """
    raw = path.read_bytes()
    try:
        model_file = onnx.load_from_string(raw)
        metadata = {prop.key: prop.value for prop in model_file.metadata_props}
        training_config = json.loads(metadata.get("training_config", "{}"))
    except Exception as error:  # protobuf's DecodeError, JSON's: either way not a file of ours
        raise ValueError(f"{path}: not a handmocap ONNX model ({error})") from None
    if metadata.get("handmocap.model") != "iknet" or not {"model", "step"} <= training_config.keys():
        raise ValueError(f"{path}: not a trained handmocap IKNet (no model and step in its training_config)")
    try:
        iknet = IKNet(IKNetConfig(**training_config["model"]))
    except (TypeError, ValueError) as error:
        raise ValueError(f"{path}: its model config {training_config['model']} is not an IKNet's: {error}") from None
    arrays = {tensor.name: numpy_helper.to_array(tensor) for tensor in model_file.graph.initializer}
    _load_folded_layers(iknet, arrays, path)
    calibrate_unfolded(iknet, _pairs(iknet), calibration_features, lambda _weight: INITIAL_ROW_NORM)
    _check_parity(iknet, raw, calibration_features, path)
    return checkpoint_from_export("iknet", path, raw, metadata, iknet)


def _pairs(iknet: IKNet) -> list[tuple[nn.Linear, nn.BatchNorm1d]]:
    return [(a, b) for a, b in itertools.pairwise(iknet.layers) if isinstance(b, nn.BatchNorm1d)]


def _load_folded_layers(iknet: IKNet, arrays: dict[str, np.ndarray], path: Path) -> None:
    """Copy the file's folded weights and biases into every Linear; the BatchNorm after one takes the bias as β and
    is left computing ``x + b'`` (γ 1, mean 0, variance 1 − ε), as ``onnx_import.calibrate_unfolded`` expects."""
    after = {linear: batchnorm for linear, batchnorm in _pairs(iknet)}
    with torch.no_grad():
        for index, layer in enumerate(iknet.layers):
            if not isinstance(layer, nn.Linear):
                continue
            weight, bias = (arrays.get(f"layers.{index}.{name}") for name in ("weight", "bias"))
            wanted = (tuple(layer.weight.shape), tuple(layer.bias.shape))
            found = tuple(None if array is None else array.shape for array in (weight, bias))
            if found != wanted:
                raise ValueError(f"{path}: layers.{index} weight and bias should be {wanted}, found {found}")
            layer.weight.copy_(torch.from_numpy(weight.copy()))
            if layer in after:
                layer.bias.zero_()
                batchnorm = after[layer]
                batchnorm.weight.fill_(1.0)
                batchnorm.bias.copy_(torch.from_numpy(bias.copy()))
                batchnorm.running_mean.zero_()
                batchnorm.running_var.fill_(1.0 - batchnorm.eps)
            else:
                layer.bias.copy_(torch.from_numpy(bias.copy()))


def _check_parity(iknet: IKNet, raw: bytes, features: torch.Tensor, path: Path) -> None:
    session = onnxruntime.InferenceSession(raw, providers=["CPUExecutionProvider"])
    (expected,) = session.run(None, {session.get_inputs()[0].name: features.numpy().astype(np.float32)})
    with torch.no_grad():
        rebuilt = iknet.eval()(features).numpy()
    error = float(np.abs(rebuilt - expected).max())
    if error > PARITY_TOLERANCE:
        raise ValueError(f"{path}: the rebuilt IKNet's rotations differ from the file's by {error:.2e}")
