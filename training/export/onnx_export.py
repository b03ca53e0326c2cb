"""Export a trained model to ONNX with its contract, checked against torch in the same call.

``export_onnx`` traces with ``torch.export`` (a dynamic batch axis ``N``), writes the contract and provenance
(``training.export.metadata``) into ``metadata_props``, validates the file with ``onnx.checker`` and then runs it in
onnxruntime on the example batch and on a batch of another size: the largest absolute difference from torch must
stay within ``tolerance`` or nothing is written.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
import onnx
import onnxruntime
import torch

log = logging.getLogger(__name__)

OPSET = 18

ParityMeasure = Callable[[Sequence[np.ndarray], Sequence[np.ndarray]], float]
"""(torch outputs, onnxruntime outputs) of one batch → the error the tolerance applies to."""


def max_abs_difference(expected: Sequence[np.ndarray], actual: Sequence[np.ndarray]) -> float:
    """The default parity measure: the largest absolute difference over every output."""
    return max(float(np.max(np.abs(e - a))) for e, a in zip(expected, actual, strict=True))


class ExportParityError(RuntimeError):
    """onnxruntime's output differs from torch's by more than the tolerance."""


def export_onnx(
    module: torch.nn.Module,
    example: torch.Tensor,
    path: Path,
    input_name: str,
    output_names: Sequence[str],
    metadata: Mapping[str, str],
    tolerance: float = 1e-4,
    parity: ParityMeasure = max_abs_difference,
) -> float:
    """Write ``module`` to ``path`` as ONNX and return the parity error.

    Args:
        module: maps one ``(N, ...)`` tensor to one tensor or a tuple of ``len(output_names)`` tensors.
        example: an example input batch (its batch axis becomes dynamic).
        metadata: string fields for ``metadata_props`` (contract and provenance).
        parity: how torch's and onnxruntime's outputs are compared (default: max absolute difference).
    """
    module = module.eval()
    program = torch.onnx.export(
        module,
        (example,),
        input_names=[input_name],
        output_names=list(output_names),
        dynamic_shapes=({0: torch.export.Dim("N")},),
        opset_version=OPSET,
        dynamo=True,
        verbose=False,
    )
    model = program.model_proto
    onnx.helper.set_model_props(model, dict(metadata))
    onnx.checker.check_model(model, full_check=True)
    temporary = path.with_suffix(".tmp.onnx")
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save_model(model, temporary)
    try:
        error = _parity(module, temporary, input_name, example, parity)
        if error > tolerance:
            raise ExportParityError(f"{path}: onnxruntime differs from torch by {error:.3g} (> {tolerance:g})")
        temporary.replace(path)
    finally:
        temporary.unlink(missing_ok=True)
    log.info("exported %s (parity %.2g)", path, error)
    return error


def _parity(
    module: torch.nn.Module, path: Path, input_name: str, example: torch.Tensor, parity: ParityMeasure
) -> float:
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    larger = torch.cat((example, example.flip(0)[:1]))
    worst = 0.0
    for batch in (example, larger):
        with torch.no_grad():
            expected = module(batch)
        expected = expected if isinstance(expected, tuple) else (expected,)
        actual = session.run(None, {input_name: batch.numpy()})
        worst = max(worst, parity([tensor.numpy() for tensor in expected], actual))
    return worst
