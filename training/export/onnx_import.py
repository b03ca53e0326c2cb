"""A training checkpoint rebuilt from an exported DetNet, so that training can go on from a shipped model.

Checkpoints live outside the repository and do not outlive the machine; ``assets/models/detnet.onnx`` does.
The export folds every BatchNorm into the convolution before it: the file holds ``W' = W·γ/√(σ² + ε)`` and
``b' = β − μ·γ/√(σ² + ε)`` per output channel, not ``W, γ, β, μ, σ²``. In evaluation the unfolded layer
must compute ``W'·x + b'``; in training BatchNorm normalises each channel by its batch statistics, so the
unfolded layer should also hand the next layer what it did before. Both hold when, for each channel with
``y = W'·x`` over calibration crops of mean ``m`` and variance ``v``, and any scale ``s > 0``::

    W = s·W',  running mean = s·m,  running variance = s²·v,  γ = √(v + ε/s²),  β = b' + m

(evaluation: ``γ·(s·y − s·m)/√(s²·v + ε) + β = y + b'`` exactly; training: the same while the batch's
statistics are the calibration's). ``γ`` comes out near the trained one, but the trained ``W``'s scale is lost
with ``σ²``, and BatchNorm makes the function blind to it while Adam's steps are not: each moves a weight by
about the learning rate, so a weight far smaller than at initialisation turns a fine-tune's learning rate into a
much larger relative step. ``s`` gives each channel of ``W`` the norm it had on average at initialisation
(Xavier-uniform, ``DetNet._initialise``). In the shipped file, ``W'``'s channels have 0.32 to 72 times that norm
(5th to 95th percentile; the smallest, 0.1–0.3, in the heads).
The optimiser's moments are not in the file either: a run started from it warms up afresh.

A ``mediapipe`` DetNet (``training.models.landmark_detnet``) loads the same way: its trunk's convolutions and
fully connected layers carry their own biases (no BatchNorm to unfold) and are copied as they are. The file holds
only what its outputs need: with DetNet's own read-out, MediaPipe's landmark and world-landmark layers
(``trunk.layers.61`` and ``.62``) are not in it, and the rebuilt net keeps the wheel's weights there (the
distillation holds the trained net's to those anyway).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime
import torch
from onnx import numpy_helper
from torch import nn

from addon.core.crop_framing import CropFraming

from ..models.detnet import DetNet, DetNetConfig, DetNetInference
from ..models.landmark_detnet import LandmarkDetNet, LandmarkDetNetInference
from ..models.variants import build_detnet
from ..runs.lineage import SOURCE_KEY, flat_lineage
from .export_model import readout_parity, sample_hand_crops

INFERENCE_PREFIX = "detnet."
"""How the exported graph names DetNet's parameters: ``DetNetInference`` holds the net as ``detnet``."""

PARITY_TOLERANCE = 1e-4
"""The largest ``readout_parity`` between the rebuilt net and the file, as the export itself allows."""
READOUT_ONLY_TRUNK_LAYERS = frozenset({"trunk.layers.61", "trunk.layers.62"})
"""A mediapipe DetNet's layers an exported file may leave out: MediaPipe's landmark and world-landmark heads, which
only a landmark read-out (``export_model --uv-source``) puts in the file."""


def detnet_checkpoint_from_onnx(path: Path, calibration_images: torch.Tensor) -> dict[str, Any]:
    """The ``training.runs.loop`` checkpoint fields a fine-tune starts from, rebuilt from an exported DetNet.

    ``calibration_images`` are ``(N, S, S, 3)`` RGB crops in [0, 255] at the variant's crop size ``S`` (128, or 224
    for ``mediapipe``; training batches, N of 32 or more)
    whose per-channel statistics become the BatchNorm statistics (module docstring). The result has the fields of
    ``checkpoint_from_export``. Raises ``ValueError`` naming the file when it is not
    a trained handmocap DetNet with folded BatchNorms, its weights do not fit the model it names, or the rebuilt
    net's read-out (``readout.uv_source``'s, for a mediapipe DetNet) on the sample clip's hand crops, framed as the
    file's ``crop.*`` say, differs from onnxruntime's on the file by more than 1e-4.
    """
    raw = path.read_bytes()
    model_file = onnx.load_from_string(raw)
    metadata = {prop.key: prop.value for prop in model_file.metadata_props}
    training_config = json.loads(metadata.get("training_config", "{}"))
    if metadata.get("handmocap.model") != "detnet" or not {"model", "step"} <= training_config.keys():
        raise ValueError(f"{path}: not a trained handmocap DetNet (no model and step in its training_config)")
    if any(node.op_type == "BatchNormalization" for node in model_file.graph.node):
        raise ValueError(f"{path}: its BatchNorms are not folded into the convolutions; only folded exports load")
    try:
        detnet = build_detnet(DetNetConfig(**training_config["model"]))
    except (TypeError, ValueError) as error:
        raise ValueError(f"{path}: its model config {training_config['model']} is not a DetNet's: {error}") from None
    pairs = _load_folded_weights(detnet, model_file, path)
    calibrate_unfolded(detnet, pairs, calibration_images, _initial_norm)
    _check_parity(detnet, path, metadata)
    return checkpoint_from_export("detnet", path, raw, metadata, detnet)


def checkpoint_from_export(
    task: str, path: Path, raw: bytes, metadata: dict[str, str], model: nn.Module
) -> dict[str, Any]:
    """The ``training.runs.loop`` checkpoint fields of the exported ``task`` model in ``path`` (its bytes ``raw``,
    its ``metadata_props`` ``metadata``), whose weights ``model`` now holds: ``task``, ``model_config``, ``model``
    (state dict), ``name`` (the path with the file's SHA-256 prefix and training commit, since a shipped file is
    replaced in place), ``step`` (the exported run's own steps), ``first_batch`` (its ancestors' steps, so a
    fine-tune draws batches past the whole lineage's), ``data`` (the file's ``training_data``, lineage flat) and
    ``metrics``. Raises ``ValueError`` naming the file where its provenance is not JSON."""
    try:
        training_config = json.loads(metadata["training_config"])
        data = flat_lineage(json.loads(metadata.get("training_data", "{}")))
        metrics = json.loads(metadata.get("metrics", "{}"))
    except (KeyError, ValueError) as error:
        raise ValueError(f"{path}: its provenance metadata is not readable ({error})") from None
    digest = hashlib.sha256(raw).hexdigest()[:12]
    return {
        "task": task,
        "model_config": training_config["model"],
        "model": model.state_dict(),
        "name": f"{path} (sha256 {digest}…, training commit {metadata.get('training_commit', 'unknown')})",
        "step": int(training_config["step"]),
        "first_batch": sum(int(ancestor["step"]) for ancestor in data.get(SOURCE_KEY, [])),
        "data": data,
        "metrics": metrics,
    }


def _load_folded_weights(
    detnet: DetNet | LandmarkDetNet, model_file: onnx.ModelProto, path: Path
) -> list[tuple[nn.Conv2d, nn.BatchNorm2d]]:
    """Copy every convolution's folded weight and bias into ``detnet``, and a mediapipe trunk's fully connected
    layers; returns the (conv, BatchNorm) pairs.

    Each BatchNorm is left computing ``x + b'`` (γ 1, β the folded bias, mean 0, variance 1 − ε), so the
    net already matches the file in evaluation; ``calibrate_unfolded`` then gives it real statistics. A layer of
    ``READOUT_ONLY_TRUNK_LAYERS`` the file does not hold keeps the wheel's weights (module docstring); any other
    missing one raises, naming it.
    """
    arrays = {tensor.name: numpy_helper.to_array(tensor) for tensor in model_file.graph.initializer}
    conv_bias = {
        node.input[1]: node.input[2] for node in model_file.graph.node if node.op_type == "Conv" and len(node.input) > 2
    }
    followers = _batchnorm_after_conv(detnet)
    batchnorms = [module for module in detnet.modules() if isinstance(module, nn.BatchNorm2d)]
    if len(batchnorms) != len(followers):
        raise ValueError(f"{path}: DetNet has BatchNorms that follow no convolution; they cannot be unfolded")
    pairs = []
    for name, conv in detnet.named_modules():
        if not isinstance(conv, nn.Conv2d | nn.Linear):
            continue
        weight_name = f"{INFERENCE_PREFIX}{name}.weight"
        if isinstance(detnet, LandmarkDetNet) and name in READOUT_ONLY_TRUNK_LAYERS and weight_name not in arrays:
            continue
        weight = _array(arrays, weight_name, conv.weight.shape, path)
        batchnorm = followers.get(conv)
        bias_shape = (conv.weight.shape[0],) if batchnorm is not None or conv.bias is not None else None
        if isinstance(conv, nn.Linear) and conv.bias is not None:
            conv_bias[weight_name] = f"{INFERENCE_PREFIX}{name}.bias"
        if (weight_name in conv_bias) != (bias_shape is not None):
            raise ValueError(f"{path}: {weight_name}'s bias does not match DetNet's layer {name}")
        with torch.no_grad():
            conv.weight.copy_(weight)
            if bias_shape is None:
                continue
            bias = _array(arrays, conv_bias[weight_name], bias_shape, path)
            if batchnorm is None:
                conv.bias.copy_(bias)
                continue
            batchnorm.weight.fill_(1.0)
            batchnorm.bias.copy_(bias)
            batchnorm.running_mean.zero_()
            batchnorm.running_var.fill_(1.0 - batchnorm.eps)
        pairs.append((conv, batchnorm))
    return pairs


def _array(arrays: dict[str, np.ndarray], name: str, shape: tuple[int, ...], path: Path) -> torch.Tensor:
    """The initializer ``name`` as a float32 tensor of ``shape``; a missing or misshapen one raises."""
    if name not in arrays:
        raise ValueError(f"{path}: no initializer {name!r}; another DetNet variant?")
    if tuple(arrays[name].shape) != tuple(shape):
        raise ValueError(f"{path}: {name} is {tuple(arrays[name].shape)}, DetNet needs {tuple(shape)}")
    return torch.from_numpy(arrays[name].astype(np.float32))


def _batchnorm_after_conv(model: nn.Module) -> dict[nn.Conv2d, nn.BatchNorm2d]:
    """Each convolution that a BatchNorm directly follows in a ``Sequential`` (as ``conv_bn`` builds them)."""
    followers = {}
    for module in model.modules():
        if isinstance(module, nn.Sequential):
            for first, second in itertools.pairwise(module):
                if isinstance(first, nn.Conv2d) and isinstance(second, nn.BatchNorm2d):
                    followers[first] = second
    return followers


def calibrate_unfolded(
    model: nn.Module,
    pairs: Sequence[tuple[nn.Module, nn.Module]],
    inputs: torch.Tensor,
    initial_norm: Callable[[torch.Tensor], float],
) -> None:
    """Scale each output channel of every layer in ``pairs`` (a convolution or Linear, then the BatchNorm folded into
    it, left computing ``x + b'``; channels on dim 1 of the layer's output) to ``initial_norm(weight)``, and give the
    BatchNorm that channel's statistics over one pass of ``model`` on ``inputs`` (module docstring)."""
    statistics: dict[nn.Module, tuple[torch.Tensor, torch.Tensor]] = {}

    def record(layer: nn.Module, _inputs: tuple[torch.Tensor, ...], output: torch.Tensor) -> None:
        dims = [dim for dim in range(output.dim()) if dim != 1]
        statistics[layer] = (output.mean(dim=dims), output.var(dim=dims, unbiased=False))

    hooks = [layer.register_forward_hook(record) for layer, _ in pairs]
    model.eval()
    try:
        with torch.no_grad():
            model(inputs)
    finally:
        for hook in hooks:
            hook.remove()
    with torch.no_grad():
        for layer, batchnorm in pairs:
            mean, variance = statistics[layer]
            scale = initial_norm(layer.weight) / layer.weight.flatten(1).norm(dim=1).clamp_min(1e-12)
            layer.weight.mul_(scale.view(-1, *[1] * (layer.weight.dim() - 1)))
            batchnorm.running_mean.copy_(scale * mean)
            batchnorm.running_var.copy_(scale.square() * variance)
            batchnorm.weight.copy_(torch.sqrt(variance + batchnorm.eps / scale.square()))
            batchnorm.bias.add_(mean)


def _initial_norm(weight: torch.Tensor) -> float:
    """The expected norm of one output channel of ``weight`` (out, in/groups, kh, kw) under Xavier-uniform init.

    Each entry has variance ``2/(fan_in + fan_out)``, ``fan_in = in/groups·kh·kw`` entries per channel.
    """
    fan_in = weight[0].numel()
    fan_out = weight.shape[0] * weight[0, 0].numel()
    return math.sqrt(2.0 * fan_in / (fan_in + fan_out))


def _check_parity(detnet: DetNet | LandmarkDetNet, path: Path, metadata: dict[str, str]) -> None:
    """Raise unless the rebuilt net's read-out matches onnxruntime's on ``path`` (``readout_parity`` ≤ 1e-4), on
    the sample's hand crops framed as the file says."""
    crops = sample_hand_crops(CropFraming.from_metadata(metadata))
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    expected = session.run(None, {"images": crops.numpy()})
    if isinstance(detnet, LandmarkDetNet):
        graph = LandmarkDetNetInference(detnet, metadata.get("readout.uv_source", "heatmaps"))
    else:
        graph = DetNetInference(detnet)
    with torch.no_grad():
        rebuilt = [output.numpy() for output in graph(crops)]
    error = readout_parity(expected, rebuilt)
    if error > PARITY_TOLERANCE:
        raise ValueError(f"{path}: the rebuilt DetNet differs from the file by {error:.2g} (> {PARITY_TOLERANCE})")
