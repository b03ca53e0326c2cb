"""Read an ONNX model's signature and metadata through onnxruntime (no torch, no onnx needed)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..core.errors import HandMocapError


class ModelFileError(HandMocapError, ValueError):
    """An ONNX model file is missing or unreadable; the message names the file."""


@dataclass(frozen=True)
class TensorSignature:
    name: str
    type: str
    shape: tuple[int | str | None, ...]


@dataclass(frozen=True)
class ModelFile:
    """What a session reports about a model: inputs, outputs and ``metadata_props``."""

    path: Path
    inputs: tuple[TensorSignature, ...]
    outputs: tuple[TensorSignature, ...]
    metadata: dict[str, str]


def read_model_file(path: Path) -> ModelFile:
    """Open ``path`` in an onnxruntime CPU session and read its signature and custom metadata."""
    import onnxruntime  # imported here so that commands which need no model start without it

    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    try:
        session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    except Exception as error:  # onnxruntime raises its own untyped errors for files it cannot parse
        raise ModelFileError(f"{path}: not a readable ONNX model ({error})") from None

    def signatures(items: list) -> tuple[TensorSignature, ...]:
        return tuple(TensorSignature(item.name, item.type, tuple(item.shape)) for item in items)

    return ModelFile(
        path=path,
        inputs=signatures(session.get_inputs()),
        outputs=signatures(session.get_outputs()),
        metadata=dict(session.get_modelmeta().custom_metadata_map),
    )
