"""The contract each shipped ONNX model carries in its ``metadata_props`` (DESIGN.md, ONNX models).

The exporter writes these fields; the runners read them back at load and refuse a file whose
contract differs, naming the field. Values are strings (ONNX metadata is string → string); ``metrics``
and ``training_config`` hold JSON.
"""

from __future__ import annotations

from collections.abc import Mapping

from .errors import HandMocapError
from .skeleton import JOINT_NAMES

CONTRACT_VERSION = "1"
JOINT_ORDER = ",".join(JOINT_NAMES)

DETNET_CONTRACT: dict[str, str] = {
    "handmocap.contract": CONTRACT_VERSION,
    "handmocap.model": "detnet",
    "input.images": "float32 [N,128,128,3] RGB in 0..255, NHWC; normalisation is inside the graph",
    "output.uv": "float32 [N,21,2] joint pixels in the 128x128 crop, u right, v down",
    "output.xyz": "float32 [N,21,3] camera axes, relative to the middle MCP, divided by the wrist-middle MCP length",
    "output.confidence": "float32 [N,21] heatmap peak per joint",
    "joint_order": JOINT_ORDER,
    "handedness": "right",
}

IKNET_CONTRACT: dict[str, str] = {
    "handmocap.contract": CONTRACT_VERSION,
    "handmocap.model": "iknet",
    "input.features": "float32 [N,84,3] [X, D, X_ref, D_ref]: normalised joints, unit bone directions, rest ones",
    "output.quat_global": "float32 [N,21,4] unit (w,x,y,z) global bone rotations, rest frame to camera axes",
    "joint_order": JOINT_ORDER,
    "handedness": "right",
}

PROVENANCE_FIELDS: tuple[str, ...] = ("training_commit", "training_data", "training_config", "metrics")
"""Written by the exporter beside the contract; informative, not checked."""


class ModelContractError(HandMocapError, ValueError):
    """An ONNX model's metadata does not match the contract its runner expects."""


def check_contract(metadata: Mapping[str, str], expected: Mapping[str, str], source: str) -> None:
    """Raise ``ModelContractError`` naming the first field of ``expected`` that ``metadata`` lacks or differs in."""
    for field, value in expected.items():
        if field not in metadata:
            raise ModelContractError(f"{source}: metadata lacks {field!r} (expected {value!r})")
        if metadata[field] != value:
            raise ModelContractError(f"{source}: metadata {field!r} is {metadata[field]!r}, expected {value!r}")
