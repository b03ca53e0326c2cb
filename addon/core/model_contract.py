"""The contract each shipped ONNX model carries in its ``metadata_props`` (DESIGN.md, ONNX models).

The exporter writes these fields; the runners read them back at load and refuse a file whose
contract differs, naming the field. Values are strings (ONNX metadata is string → string); ``metrics``
and ``training_config`` hold JSON.
"""

from __future__ import annotations

from collections.abc import Mapping

from .crop_framing import CropFraming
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

DETNET_HEADS_CONTRACT: dict[str, str] = {
    "output.presence": "float32 [N] probability that the crop holds a hand",
    "output.handedness": "float32 [N] probability that the hand in the crop, as given, is a right hand",
}
"""The further outputs of a DetNet that kept MediaPipe's heads (the ``mediapipe`` variant)."""


def detnet_contract(framing: CropFraming, heads: bool = False) -> dict[str, str]:
    """The contract of a DetNet reading ``framing``'s crops: ``DETNET_CONTRACT`` with its crop size, and with
    ``heads`` the presence and handedness outputs. The exporter writes the framing's own ``crop.*`` fields beside
    them; files from before those fields are 128 px, unturned ones (``CropFraming.from_metadata``)."""
    size = framing.size
    contract = {
        **DETNET_CONTRACT,
        "input.images": f"float32 [N,{size},{size},3] RGB in 0..255, NHWC; normalisation is inside the graph",
        "output.uv": f"float32 [N,21,2] joint pixels in the {size}x{size} crop, u right, v down",
    }
    return {**contract, **DETNET_HEADS_CONTRACT} if heads else contract


PALM_DETECTOR_CONTRACT: dict[str, str] = {
    "handmocap.contract": CONTRACT_VERSION,
    "handmocap.model": "palm_detector",
    "input.images": "float32 [N,192,192,3] RGB in 0..255, NHWC, a letterboxed frame; normalisation is inside the graph",
    "output.boxes": "float32 [N,2016,18] per SSD anchor: palm box centre x, y, width, height and 7 keypoints x, y, "
    "input pixels relative to the anchor",
    "output.scores": "float32 [N,2016] logit of a palm at each anchor",
}
"""MediaPipe's palm detector as converted (``addon.inference.palm_detector`` decodes its anchors)."""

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
