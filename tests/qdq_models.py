"""Inputs for the small ONNX networks of the int8 tools' tests, and their QDQ quantisation as ``quantize_detnet``
makes it."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import onnx


def blurred_images(count: int, size: int, seed: int) -> np.ndarray:
    """``(count, 3, size, size)`` float32 blurred noise in [0, 1]: images with structure rather than white noise."""
    noise = np.random.default_rng(seed).random((count, size, size, 3)).astype(np.float32)
    return np.stack([cv2.GaussianBlur(image, (0, 0), 1.5).transpose(2, 0, 1) for image in noise])


def quantised(source: Path, out: Path, images: np.ndarray, float_nodes: Sequence[str] = ()) -> onnx.ModelProto:
    """``source`` in QDQ, calibrated on ``images`` (``(N, 3, H, W)``, its ``images`` input) with MinMax ranges:
    weights int8 per output channel, activations uint8; the nodes named in ``float_nodes`` kept float."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

    class Images(CalibrationDataReader):
        def __init__(self) -> None:
            self.batches = iter([{"images": images}])

        def get_next(self) -> dict[str, np.ndarray] | None:
            return next(self.batches, None)

    quantize_static(
        str(source),
        str(out),
        Images(),
        quant_format=QuantFormat.QDQ,
        per_channel=True,
        activation_type=QuantType.QUInt8,
        weight_type=QuantType.QInt8,
        nodes_to_exclude=list(float_nodes),
    )
    return onnx.load(out)
