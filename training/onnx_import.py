"""A training checkpoint rebuilt from an exported DetNet, so that training can go on from a shipped model.

Checkpoints live outside the repository and do not outlive the machine; ``assets/models/detnet.onnx`` does.
The export folds every BatchNorm into the convolution before it: the file holds ``W' = W·γ/√(σ² + ε)`` and
``b' = β − μ·γ/√(σ² + ε)`` per output channel, not ``W, γ, β, μ, σ²``. In evaluation the unfolded layer
must compute ``W'·x + b'``; in training BatchNorm normalises each channel by its batch statistics, so the
unfolded layer should also hand the next layer what it did before. Both hold when, for each channel with
``y = W'·x`` over calibration crops of mean ``m`` and variance ``v``::

    W = W',  running mean = m,  running variance = v,  γ = √(v + ε),  β = b' + m

(evaluation: ``γ·(y − m)/√(v + ε) + β = y + b'`` exactly; training: the same while the batch's statistics
are the calibration's). The optimiser's moments are not in the file: a run started from it warms up afresh.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from pathlib import Path
from typing import Any

import onnx
import torch
from onnx import numpy_helper
from torch import nn

from .lineage import SOURCE_KEY
from .models.detnet import DetNet, DetNetConfig

INFERENCE_PREFIX = "detnet."
"""How the exported graph names DetNet's parameters: ``DetNetInference`` holds the net as ``detnet``."""


def detnet_checkpoint_from_onnx(path: Path, calibration_images: torch.Tensor) -> dict[str, Any]:
    """The ``training.loop`` checkpoint fields a fine-tune starts from, rebuilt from an exported DetNet.

    ``calibration_images`` are ``(N, 128, 128, 3)`` RGB crops in [0, 255] (training batches; N of 32 or more)
    whose per-channel statistics become the BatchNorm statistics (module docstring). The result has
    ``task``, ``model_config``, ``model`` (state dict), ``name`` (the path with the file's SHA-256 prefix and
    training commit, since a shipped file is replaced in place), ``step`` (the exported run's own steps),
    ``first_batch`` (its ancestors' steps, so a fine-tune draws batches past the whole lineage's) and
    ``data`` (the file's flat ``training_data``). Raises ``ValueError`` naming the file when it is not a
    trained handmocap DetNet or its weights do not fit the model it names.
    """
    model_file = onnx.load(str(path))
    metadata = {prop.key: prop.value for prop in model_file.metadata_props}
    if metadata.get("handmocap.model") != "detnet" or "training_config" not in metadata:
        raise ValueError(f"{path}: not a trained handmocap DetNet (no detnet training_config in its metadata)")
    training_config = json.loads(metadata["training_config"])
    data = json.loads(metadata.get("training_data", "{}"))
    model_config = training_config["model"]
    detnet = DetNet(DetNetConfig(**model_config))
    batchnorms = _load_folded_weights(detnet, model_file, path)
    _calibrate(detnet, batchnorms, calibration_images)
    ancestors = data.get(SOURCE_KEY, [])
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    return {
        "task": "detnet",
        "model_config": model_config,
        "model": detnet.state_dict(),
        "name": f"{path} (sha256 {digest}…, training commit {metadata.get('training_commit', 'unknown')[:7]})",
        "step": int(training_config["step"]),
        "first_batch": sum(int(ancestor["step"]) for ancestor in ancestors),
        "data": data,
        "metrics": json.loads(metadata.get("metrics", "{}")),
    }


def _load_folded_weights(
    detnet: DetNet, model_file: onnx.ModelProto, path: Path
) -> list[tuple[nn.Conv2d, nn.BatchNorm2d]]:
    """Copy every convolution's folded weight and bias into ``detnet``; returns the (conv, BatchNorm) pairs.

    Each BatchNorm is left computing ``x + b'`` (γ 1, β the folded bias, mean 0, variance 1 − ε), so the
    net already matches the file in evaluation; ``_calibrate`` then gives it real statistics.
    """
    arrays = {tensor.name: numpy_helper.to_array(tensor) for tensor in model_file.graph.initializer}
    conv_bias = {
        node.input[1]: node.input[2] for node in model_file.graph.node if node.op_type == "Conv" and len(node.input) > 2
    }
    followers = _batchnorm_after_conv(detnet)
    pairs = []
    for name, conv in detnet.named_modules():
        if not isinstance(conv, nn.Conv2d):
            continue
        weight_name = f"{INFERENCE_PREFIX}{name}.weight"
        if weight_name not in arrays:
            raise ValueError(f"{path}: no weight {weight_name!r} for DetNet({detnet.config}); another model variant?")
        weight = torch.from_numpy(arrays[weight_name].copy())
        if weight.shape != conv.weight.shape:
            raise ValueError(f"{path}: {weight_name} is {tuple(weight.shape)}, DetNet needs {tuple(conv.weight.shape)}")
        bias = torch.from_numpy(arrays[conv_bias[weight_name]].copy()) if weight_name in conv_bias else None
        with torch.no_grad():
            conv.weight.copy_(weight)
            batchnorm = followers.get(conv)
            if batchnorm is None:
                if (bias is None) != (conv.bias is None):
                    raise ValueError(f"{path}: {weight_name}'s bias does not match DetNet's convolution")
                if bias is not None:
                    conv.bias.copy_(bias)
                continue
            batchnorm.weight.fill_(1.0)
            batchnorm.bias.copy_(bias if bias is not None else torch.zeros_like(batchnorm.bias))
            batchnorm.running_mean.zero_()
            batchnorm.running_var.fill_(1.0 - batchnorm.eps)
        pairs.append((conv, batchnorm))
    return pairs


def _batchnorm_after_conv(model: nn.Module) -> dict[nn.Conv2d, nn.BatchNorm2d]:
    """Each convolution that a BatchNorm directly follows in a ``Sequential`` (as ``conv_bn`` builds them)."""
    followers = {}
    for module in model.modules():
        if isinstance(module, nn.Sequential):
            for first, second in itertools.pairwise(module):
                if isinstance(first, nn.Conv2d) and isinstance(second, nn.BatchNorm2d):
                    followers[first] = second
    return followers


def _calibrate(detnet: DetNet, pairs: list[tuple[nn.Conv2d, nn.BatchNorm2d]], calibration_images: torch.Tensor) -> None:
    """Give each BatchNorm its convolution's statistics over ``calibration_images`` (module docstring)."""
    statistics: dict[nn.Conv2d, tuple[torch.Tensor, torch.Tensor]] = {}

    def record(conv: nn.Module, _inputs: tuple[torch.Tensor, ...], output: torch.Tensor) -> None:
        statistics[conv] = (output.mean(dim=(0, 2, 3)), output.var(dim=(0, 2, 3), unbiased=False))

    hooks = [conv.register_forward_hook(record) for conv, _ in pairs]
    detnet.eval()
    with torch.no_grad():
        detnet(calibration_images)
        for conv, batchnorm in pairs:
            mean, variance = statistics[conv]
            batchnorm.running_mean.copy_(mean)
            batchnorm.running_var.copy_(variance)
            batchnorm.weight.copy_(torch.sqrt(variance + batchnorm.eps))
            batchnorm.bias.add_(mean)
    for hook in hooks:
        hook.remove()
