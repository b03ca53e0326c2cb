"""Quantisation-aware fine-tuning of an int8 DetNet: its weights learn to give the float model's maps under the
file's own rounding, its activations' scales fixed.

Static quantisation leaves DetNet's int8 joints 2.5 px from the float model's on held-out renders, bias correction
2.0 px, and most of what is left is the activations' rounding, which no choice of weight rounding or bias undoes
(``HISTORY.md``). Here the quantised file runs in torch (``QdqGraph``: activations rounded at the file's scales,
weights at the scales their values give), starting from the float weights, and is trained to match the float model
on rendered crops (the teacher, run by onnxruntime): its heatmaps, location maps and uv, and the presence and
handedness heads. The weights go back into the file's int8 and int32 initialisers (``write_weights``); nothing else
in it changes, so onnxruntime runs it as before, at the same speed.

The distillation needs no labels: the float model is the target, so the int8 model can at best reach it (it does
not learn anything new about hands, and cannot be trained past what the float file knows). Step ``k`` trains on
batch ``k`` (``batch_of_step``), so a run stopped and resumed from its checkpoint trains as one that was not.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime
import torch
from onnx import numpy_helper

from addon.core.atomic import replacing
from addon.inference.runners import DISABLED_OPTIMIZERS
from training.runs.loop import check_same_settings, load_checkpoint

from .qdq_graph import WEIGHT_LEVELS, QdqGraph, source_weights, tensor_producers, weight_channels_scale

MAP_TENSORS = ("sigmoid_2", "conv2d_61")
"""The exported DetNet's heatmaps (after their sigmoid) and location maps, by tensor name, matched as maps."""
HEAD_OUTPUTS = ("presence", "handedness")
"""The graph outputs of MediaPipe's kept heads, matched as probabilities."""
UV_WEIGHT = 0.1
"""Weight of the uv term (mean crop pixels from the float model's joints) beside the maps' relative errors."""
UV_CONFIDENCE = 0.1
"""The uv term counts the joints the float model finds at least this sure (not a crop without a hand)."""


@dataclass(frozen=True)
class FineTuneSettings:
    """How ``fine_tune`` trains: Adam for ``steps`` batches, its learning rate from ``learning_rate`` down to 0 on a
    half cosine (the weights settle on their rounding at the end), logging every ``log_every``."""

    steps: int = 800
    learning_rate: float = 1e-5
    log_every: int = 20


class FloatTeacher:
    """The float DetNet by onnxruntime, returning its outputs and ``MAP_TENSORS`` for a batch of crops."""

    def __init__(self, source: onnx.ModelProto) -> None:
        model = onnx.ModelProto()
        model.CopyFrom(source)
        present = {output.name for output in model.graph.output}
        for name in MAP_TENSORS:
            if name not in present:
                model.graph.output.append(onnx.helper.make_tensor_value_info(name, onnx.TensorProto.FLOAT, None))
        self.session = onnxruntime.InferenceSession(
            model.SerializeToString(), providers=["CPUExecutionProvider"], disabled_optimizers=list(DISABLED_OPTIMIZERS)
        )
        self.names = [output.name for output in self.session.get_outputs()]

    def __call__(self, images: np.ndarray) -> dict[str, torch.Tensor]:
        outputs = self.session.run(None, {self.session.get_inputs()[0].name: images})
        return {name: torch.from_numpy(value) for name, value in zip(self.names, outputs, strict=True)}


def distillation_loss(
    student: dict[str, torch.Tensor], teacher: dict[str, torch.Tensor]
) -> tuple[torch.Tensor, dict[str, float]]:
    """The fine-tune's loss and its terms: each map's squared error relative to the teacher map's mean square, the
    kept heads' squared error, and ``UV_WEIGHT`` × the mean uv distance in crop pixels of the joints whose teacher
    confidence is at least ``UV_CONFIDENCE``."""
    terms = {
        name: ((student[name] - teacher[name]) ** 2).mean() / (teacher[name] ** 2).mean().clamp_min(1e-12)
        for name in MAP_TENSORS
    }
    terms.update({name: ((student[name] - teacher[name]) ** 2).mean() for name in HEAD_OUTPUTS})
    found = (teacher["confidence"] >= UV_CONFIDENCE).to(student["uv"].dtype)
    distance = torch.linalg.vector_norm(student["uv"] - teacher["uv"], dim=-1)
    uv_px = (distance * found).sum() / found.sum().clamp_min(1.0)
    loss = sum(terms.values()) + UV_WEIGHT * uv_px
    return loss, {**{name: value.item() for name, value in terms.items()}, "uv_px": uv_px.item()}


def fine_tune(
    quantized: onnx.ModelProto,
    source: onnx.ModelProto,
    batch_of_step: Callable[[int], np.ndarray],
    settings: FineTuneSettings = FineTuneSettings(),  # noqa: B008 (frozen, so a shared default is safe)
    checkpoint: Path | None = None,
    on_log: Callable[[int, dict[str, float]], None] | None = None,
    data: dict[str, Any] | None = None,
) -> QdqGraph:
    """Train ``quantized``'s weights (started from ``source``'s float ones) to give ``source``'s outputs.

    Args:
        quantized: the QDQ file ``source`` was quantised to.
        source: the float DetNet file.
        batch_of_step: step ``k`` → its ``(B, S, S, 3)`` float32 RGB crops in 0–255, framed as the model reads them.
        checkpoint: where to keep the weights, the optimiser and the step (outside the repository); a run whose
            checkpoint exists goes on from it, refused (``ValueError``, naming the field) where the two files,
            ``settings`` (but ``log_every``) or ``data`` differ from those it was saved with.
        on_log: called every ``settings.log_every`` steps, and at the last, with the step and the mean of the loss
            terms over the steps since the last call.
        data: a JSON-able description of what ``batch_of_step`` draws from, checked on a resume.

    Returns:
        The trained graph (``write_weights`` puts its weights into the file).
    """
    graph = QdqGraph(quantized, source_weights(quantized, source))
    teacher = FloatTeacher(source)
    optimiser = torch.optim.Adam(graph.parameters(), lr=settings.learning_rate)
    run = _run_description(quantized, source, settings, data or {})
    step = 0
    if checkpoint is not None and checkpoint.exists():
        state = load_checkpoint(checkpoint)
        check_same_settings("fine-tune", state.get("run", {}), run, checkpoint)
        graph.load_state_dict(state["graph"])
        optimiser.load_state_dict(state["optimiser"])
        step = int(state["step"])
    wanted = MAP_TENSORS + HEAD_OUTPUTS + ("uv",)
    totals: dict[str, float] = {}
    logged_at = step
    while step < settings.steps:
        for group in optimiser.param_groups:
            group["lr"] = settings.learning_rate * 0.5 * (1.0 + math.cos(math.pi * step / settings.steps))
        images = batch_of_step(step)
        target = teacher(images)
        loss, terms = distillation_loss(graph(torch.from_numpy(images), wanted), target)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        step += 1
        for name, value in terms.items():
            totals[name] = totals.get(name, 0.0) + value
        if step % settings.log_every == 0 or step == settings.steps:
            if on_log is not None:
                on_log(step, {name: value / (step - logged_at) for name, value in totals.items()})
            totals, logged_at = {}, step
            if checkpoint is not None:
                checkpoint.parent.mkdir(parents=True, exist_ok=True)
                state = {"graph": graph.state_dict(), "optimiser": optimiser.state_dict(), "step": step, "run": run}
                with replacing(checkpoint) as staged:
                    torch.save(state, staged)
    return graph


def _run_description(
    quantized: onnx.ModelProto, source: onnx.ModelProto, settings: FineTuneSettings, data: dict[str, Any]
) -> dict[str, Any]:
    """What a resumed fine-tune must share with the run that saved the checkpoint: both files (sha256 of their
    serialised graphs and weights), the settings but ``log_every``, and the data's description."""
    fingerprints = {
        f"{name}_sha256": hashlib.sha256(model.SerializeToString(deterministic=True)).hexdigest()
        for name, model in (("quantized", quantized), ("source", source))
    }
    tuned = {key: value for key, value in dataclasses.asdict(settings).items() if key != "log_every"}
    return {**fingerprints, **tuned, "data": data}


def write_weights(quantized: onnx.ModelProto, graph: QdqGraph) -> onnx.ModelProto:
    """A copy of ``quantized`` holding ``graph``'s weights: each int8 weight and its per-channel scale recomputed
    (``weight_channels_scale``), each int32 bias at its input's scale times the new weight scale, float weights as
    they are; activations' scales, nodes and metadata unchanged."""
    model = onnx.ModelProto()
    model.CopyFrom(quantized)
    initialisers = {tensor.name: tensor for tensor in model.graph.initializer}
    producers = tensor_producers(model.graph)

    def store(name: str, value: np.ndarray) -> None:
        dtype = numpy_helper.to_array(initialisers[name]).dtype
        initialisers[name].CopyFrom(numpy_helper.from_array(value.astype(dtype), name))

    with torch.no_grad():
        for node in model.graph.node:
            if node.op_type not in ("Conv", "Gemm"):
                continue
            weight_name = node.input[1]
            weight = graph.weights[graph.parameter_of[weight_name]]
            weight_dequantizer = producers.get(weight_name)
            weight_scale = None
            if weight_dequantizer is not None and weight_dequantizer.op_type == "DequantizeLinear":
                weight_scale = weight_channels_scale(weight)
                levels = torch.round(weight / weight_scale.reshape(-1, *[1] * (weight.dim() - 1)))
                store(weight_dequantizer.input[0], levels.clamp(-WEIGHT_LEVELS, WEIGHT_LEVELS).numpy())
                store(weight_dequantizer.input[1], weight_scale.numpy())
            else:
                store(weight_name, weight.numpy())
            if len(node.input) < 3 or not node.input[2]:
                continue
            bias = graph.weights[graph.parameter_of[node.input[2]]]
            bias_dequantizer = producers.get(node.input[2])
            if bias_dequantizer is not None and bias_dequantizer.op_type == "DequantizeLinear":
                if weight_scale is None:
                    raise ValueError(f"node {node.name}: an int32 bias beside a float weight")
                input_scale = numpy_helper.to_array(initialisers[producers[node.input[0]].input[1]])
                bias_scale = (torch.from_numpy(np.array(input_scale, dtype=np.float32)) * weight_scale).numpy()
                store(bias_dequantizer.input[0], np.round(bias.numpy() / bias_scale))
                store(bias_dequantizer.input[1], bias_scale)
            else:
                store(node.input[2], bias.numpy())
    return model
