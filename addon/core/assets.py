"""Where the bundled assets live, in a source checkout and in the packaged extension."""

from __future__ import annotations

from pathlib import Path

DETNET_MODEL = "models/detnet.onnx"
DETNET_INT8_MODEL = "models/detnet_int8.onnx"
IKNET_MODEL = "models/iknet.onnx"
PALM_DETECTOR_MODEL = "models/palm_detector.onnx"
HAND_MODEL = "hand_model.npz"
SAMPLE_CLIP = "samples/hand.mp4"
SAMPLE_TRUTH = "samples/hand_truth.npz"
TWO_HAND_CLIP = "samples/hands.mp4"
TWO_HAND_TRUTH = "samples/hands_truth.npz"
"""The bundled assets, relative to ``assets/``."""

DETNET_PRECISIONS: dict[str, str] = {"int8": DETNET_INT8_MODEL, "fp32": DETNET_MODEL}
"""The bundled DetNet of each capture precision: the trained float model, or its int8 quantisation
(``training.export.quantize_detnet``; about 1.6 times as fast on a CPU, 0.2 points of PCK@0.1 lower on real crops:
model card, "``detnet_int8.onnx``"). ``DetNetRunner`` without a path opens the float one (the trained model, for
evaluations); a capture opens its precision's."""
DEFAULT_PRECISION = "int8"

_PACKAGE_DIR = Path(__file__).resolve().parents[1]
# The extension zip stages assets/ inside the add-on folder; a checkout keeps it beside addon/.
_CANDIDATES = (_PACKAGE_DIR / "assets", _PACKAGE_DIR.parent / "assets")


def asset_path(relative: str) -> Path:
    """Absolute path of a bundled asset, e.g. ``asset_path("hand_model.npz")``.

    Raises:
        FileNotFoundError: naming every folder searched.
    """
    for folder in _CANDIDATES:
        path = folder / relative
        if path.exists():
            return path
    searched = ", ".join(str(folder) for folder in _CANDIDATES)
    raise FileNotFoundError(f"bundled asset {relative!r} not found in {searched}")
