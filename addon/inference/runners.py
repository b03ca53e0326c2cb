"""ONNX Runtime sessions of DetNet and IKNet, with explicit providers and threads, checked against their contract.

Each runner opens its model once, refuses a file whose ``metadata_props`` differ from the contract in
``core.model_contract`` (``ModelContractError`` naming the field) or whose input/output names differ, and
then maps numpy batches to numpy batches. ``provider="cpu"`` (the default) runs on the CPU only;
``"cuda"`` puts the CUDA provider first (CPU as fallback for unsupported nodes) and needs an onnxruntime build
that has it (``onnxruntime-gpu``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..core import rotations
from ..core.assets import DETNET_MODEL, IKNET_MODEL, asset_path
from ..core.crop_framing import CropFraming
from ..core.model_contract import IKNET_CONTRACT, ModelContractError, check_contract, detnet_contract
from ..core.skeleton import NUM_JOINTS
from .model_file import ModelFileError

if TYPE_CHECKING:
    import onnxruntime

log = logging.getLogger(__name__)

PROVIDERS: dict[str, tuple[str, ...]] = {
    "cpu": ("CPUExecutionProvider",),
    "cuda": ("CUDAExecutionProvider", "CPUExecutionProvider"),
}

DISABLED_OPTIMIZERS = ("WeightBiasQuantization",)
"""onnxruntime graph optimisations the sessions leave out. ``WeightBiasQuantization`` (onnxruntime 1.20 and later)
quantises, per tensor, the float weights of every convolution that reads a quantised input, so the convolutions the
int8 DetNet keeps float on purpose (``training.export.quantize_detnet``) would run int8 all the same: on 384 held-out
renders it put the first int8 file's confidences 0.035 below the float model's instead of 0.015, its presence 0.056
from it instead of 0.038. Float files have no such convolution; older onnxruntime has no such optimisation."""

DETNET_BATCH = 16
"""Crops per DetNet call when more are given at once (bounds the session's working memory)."""

IKNET_BATCH = 256
"""Frames per IKNet call: onnxruntime's arena keeps what the largest call needed (about 20 MB at 1,024 frames, 3 MB
here); a frame costs 0.1–0.2 ms either way, under 1 % of a capture."""


class ModelOutputError(ModelFileError):
    """A model gave non-finite outputs: its weights are broken (the message names the file and the output)."""


def check_finite(path: Path, outputs: dict[str, np.ndarray]) -> None:
    """Raise ``ModelOutputError`` naming ``path`` and the first output (name → ``(N, ...)`` array) that holds a NaN or
    an infinity, with how many of the ``N`` items do; a sound model gives finite outputs for every input."""
    for name, values in outputs.items():
        bad = ~np.isfinite(values).all(axis=tuple(range(1, values.ndim)))
        if bad.any():
            raise ModelOutputError(
                f"{path}: output {name!r} is not finite (NaN or infinity) for {int(bad.sum())} of {len(values)} "
                "inputs; the model's weights are broken (re-export it, or use the bundled one)"
            )


def open_session(
    path: Path,
    contract: dict[str, str] | Callable[[Mapping[str, str], tuple[str, ...]], dict[str, str]],
    inputs: tuple[str, ...],
    outputs: tuple[str, ...] | tuple[tuple[str, ...], ...],
    provider: str,
    threads: int,
) -> onnxruntime.InferenceSession:
    """An onnxruntime session of the model at ``path``, its contract and signature checked.

    Args:
        contract: the metadata fields the file must carry (``core.model_contract``), or a function of the file's
            metadata and output names that gives them (for a contract that depends on the file's own fields).
        inputs, outputs: the tensor names the graph must have, in order; ``outputs`` may list several allowed
            signatures.
        provider: ``"cpu"`` or ``"cuda"``.
        threads: intra-op threads; 0 lets onnxruntime choose (one per physical core).

    Raises:
        ModelFileError: the file is missing or unreadable, its signature differs (names, or a fixed batch size), or
            the provider is unavailable.
        ModelContractError: its metadata differs from ``contract``.
    """
    import onnxruntime  # imported here so that commands which need no model start without it

    if provider not in PROVIDERS:
        raise ModelFileError(f"{path}: unknown provider {provider!r}; expected one of {sorted(PROVIDERS)}")
    available = onnxruntime.get_available_providers()
    if PROVIDERS[provider][0] not in available:
        raise ModelFileError(
            f"{path}: provider {provider!r} needs {PROVIDERS[provider][0]}, which this onnxruntime lacks "
            f"(it has {', '.join(available)}; CUDA needs the onnxruntime-gpu package)"
        )
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = max(0, threads)
    options.inter_op_num_threads = 1
    options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    options.log_severity_level = 3
    try:
        session = onnxruntime.InferenceSession(
            str(path), options, providers=list(PROVIDERS[provider]), disabled_optimizers=list(DISABLED_OPTIMIZERS)
        )
    except Exception as error:  # onnxruntime raises its own untyped errors for files it cannot parse
        raise ModelFileError(f"{path}: not a readable ONNX model ({error})") from None
    metadata = session.get_modelmeta().custom_metadata_map
    names = tuple(item.name for item in session.get_inputs()), tuple(item.name for item in session.get_outputs())
    if callable(contract):
        contract = contract(metadata, names[1])
    check_contract(metadata, contract, str(path))
    signatures = outputs if outputs and isinstance(outputs[0], tuple) else (outputs,)
    if names[0] != inputs or names[1] not in signatures:
        expected = f"expected {inputs} and {' or '.join(map(str, signatures))}"
        raise ModelFileError(f"{path}: graph has inputs {names[0]} and outputs {names[1]}, {expected}")
    batch = session.get_inputs()[0].shape[0]
    if isinstance(batch, int):
        raise ModelFileError(f"{path}: input {inputs[0]!r} has a fixed batch of {batch}; the contract's N is dynamic")
    log.debug("opened %s on %s with %d threads", path, session.get_providers(), threads)
    return session


@dataclass(frozen=True)
class Detections:
    """DetNet's read-out for ``N`` crops (float32 from the runner; float64 uv, xyz from several ``crop_views``).

    Attributes:
        uv: ``(N, 21, 2)`` crop pixels (u right, v down, pixel centres at integers, 0 … S − 1 for S-pixel crops).
        xyz: ``(N, 21, 3)`` camera axes, relative to the middle MCP, in units of the wrist → middle-MCP length.
        confidence: ``(N, 21)`` heatmap peak per joint, in (0, 1).
        presence: ``(N,)`` probability that the crop holds a hand, where the model has MediaPipe's heads, else None.
        handedness: ``(N,)`` probability that it is a right hand (the crop as DetNet saw it), or None.
    """

    uv: np.ndarray
    xyz: np.ndarray
    confidence: np.ndarray
    presence: np.ndarray | None = None
    handedness: np.ndarray | None = None


DETNET_OUTPUTS = ("uv", "xyz", "confidence")
DETNET_HEAD_OUTPUTS = ("presence", "handedness")


def _detnet_contract(metadata: Mapping[str, str], outputs: tuple[str, ...]) -> dict[str, str]:
    """The contract a DetNet file must meet, given the framing its metadata states and its outputs."""
    try:
        framing = CropFraming.from_metadata(metadata)
    except ValueError as error:
        raise ModelContractError(str(error)) from None
    return detnet_contract(framing, heads=outputs == (*DETNET_OUTPUTS, *DETNET_HEAD_OUTPUTS))


class DetNetRunner:
    """``detnet.onnx`` (the bundled one unless ``path`` is given): RGB crops framed as its ``framing`` says →
    ``Detections``."""

    def __init__(self, path: Path | None = None, provider: str = "cpu", threads: int = 0) -> None:
        self.path = path or asset_path(DETNET_MODEL)
        signatures = (DETNET_OUTPUTS, (*DETNET_OUTPUTS, *DETNET_HEAD_OUTPUTS))
        self.session = open_session(self.path, _detnet_contract, ("images",), signatures, provider, threads)
        self.framing = CropFraming.from_metadata(self.session.get_modelmeta().custom_metadata_map)
        self.has_heads = len(self.session.get_outputs()) > len(DETNET_OUTPUTS)

    @property
    def crop_size(self) -> int:
        """Side of the crops the model reads, pixels."""
        return self.framing.size

    def __call__(self, crops: np.ndarray) -> Detections:
        """``(N, S, S, 3)`` RGB uint8 (right-hand view: a left hand's crop is mirrored first) → ``Detections``."""
        crops = np.asarray(crops)
        size = self.crop_size
        if crops.ndim != 4 or crops.shape[1:] != (size, size, 3):
            raise ValueError(f"DetNet takes (N, {size}, {size}, 3) crops, got {crops.shape}")
        parts = [
            self.session.run(None, {"images": crops[i : i + DETNET_BATCH].astype(np.float32)})
            for i in range(0, len(crops), DETNET_BATCH)
        ]
        names = [output.name for output in self.session.get_outputs()]
        outputs = {name: np.concatenate(output) for name, output in zip(names, zip(*parts, strict=True), strict=True)}
        check_finite(self.path, outputs)
        return Detections(**outputs)


class IKNetRunner:
    """``iknet.onnx`` (the bundled one unless ``path`` is given): IKNet features → global bone rotations."""

    def __init__(self, path: Path | None = None, provider: str = "cpu", threads: int = 0) -> None:
        self.path = path or asset_path(IKNET_MODEL)
        self.session = open_session(self.path, IKNET_CONTRACT, ("features",), ("quat_global",), provider, threads)
        # One run on zeros at load: broken weights give NaN for every input, and would otherwise be found only
        # after DetNet's pass over the whole sequence.
        self(np.zeros((1, 4 * NUM_JOINTS, 3)))

    def __call__(self, features: np.ndarray) -> np.ndarray:
        """``(N, 84, 3)`` ``kinematics.iknet_input`` → ``(N, 21, 4)`` float64 unit (w, x, y, z) global rotations."""
        features = np.asarray(features, dtype=np.float32)
        if features.ndim != 3 or features.shape[1:] != (4 * NUM_JOINTS, 3):
            raise ValueError(f"IKNet takes (N, {4 * NUM_JOINTS}, 3) features, got {features.shape}")
        parts = [
            self.session.run(None, {"features": features[i : i + IKNET_BATCH]})[0]
            for i in range(0, len(features), IKNET_BATCH)
        ]
        quat = np.concatenate(parts)
        check_finite(self.path, {"quat_global": quat})
        return rotations.normalize(quat)
