"""Export a checkpoint (or an untrained DetNet) to ONNX with its contract in the metadata.

    python -m training.export.export_model iknet --checkpoint RUN/checkpoint.pt --out assets/models/iknet.onnx \
        [--evaluation evaluation.json]
    python -m training.export.export_model detnet --untrained --variant lite --out assets/models/detnet.onnx

The contract fields come from ``addon.core.model_contract``; provenance (commit, data, configs,
final training losses) from the checkpoint.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from addon.core.assets import SAMPLE_CLIP, SAMPLE_TRUTH, asset_path
from addon.core.capture_result import CaptureResult
from addon.core.crop_framing import CropFraming
from addon.core.model_contract import IKNET_CONTRACT, detnet_contract
from addon.inference.frame_source import FrameRange, open_frame_source
from addon.inference.runners import DETNET_HEAD_OUTPUTS, DETNET_OUTPUTS
from addon.inference.tracker import TrackerSettings, framed_box

from ..convert.mediapipe_wheel import provenance as source_provenance
from ..models.detnet import DetNetConfig, DetNetInference
from ..models.iknet import INPUT_ROWS, IKNet, IKNetConfig
from ..models.landmark_detnet import SOURCE_MODEL, UV_SOURCES, LandmarkDetNet, LandmarkDetNetInference
from ..models.variants import build_detnet, variant_framing
from ..runs.loop import check_task, load_checkpoint
from .metadata import provenance
from .onnx_export import export_onnx

log = logging.getLogger(__name__)


def export_iknet(checkpoint_path: Path, out: Path, evaluation: dict | None = None) -> float:
    """Export a trained IKNet checkpoint; returns the parity error.

    ``evaluation`` (the JSON ``training.evaluation.evaluate_iknet --json`` writes for these weights) puts the
    held-out headline metrics beside the final training losses in the file's ``metrics``.
    """
    checkpoint = _task_checkpoint(checkpoint_path, "iknet")
    model = IKNet(IKNetConfig(**checkpoint["model_config"]))
    model.load_state_dict(checkpoint["model"])
    example = torch.randn(4, INPUT_ROWS, 3, generator=torch.Generator().manual_seed(0))
    metrics = {"training_losses": checkpoint["metrics"]}
    if evaluation is not None:
        metrics["held_out"] = {
            f"{input_name}.{method}.{name}": values[name]
            for input_name, methods in evaluation.items()
            for method, values in methods.items()
            for name in HELD_OUT_METRICS
        }
    metadata = {**IKNET_CONTRACT, **provenance(checkpoint["data"], _training_config(checkpoint), metrics)}
    return export_onnx(model, example, out, "features", ["quat_global"], metadata)


HELD_OUT_METRICS: tuple[str, ...] = ("rotation_deg", "fk_mm", "twist_deg")
"""The figures of ``evaluate_iknet --json`` (per input, per method) that an IKNet export embeds."""


def read_evaluation(path: Path) -> dict:
    """``evaluate_iknet --json``'s output: ``{input: {method: {metric: value}}}`` with ``HELD_OUT_METRICS``.

    Raises:
        OSError: an unreadable file; ValueError: not that JSON, naming the file.
    """
    try:
        evaluation = json.loads(path.read_text())
    except ValueError as error:
        raise ValueError(f"{path}: not JSON ({error})") from None
    methods = evaluation.values() if isinstance(evaluation, dict) else [None]
    values = [value for method in methods for value in (method.values() if isinstance(method, dict) else [None])]
    if not values or not all(isinstance(value, dict) and set(HELD_OUT_METRICS) <= set(value) for value in values):
        raise ValueError(f"{path}: not the JSON evaluate_iknet --json writes (input → method → metrics)")
    return evaluation


def _task_checkpoint(path: Path, task: str) -> dict:
    """``load_checkpoint(path)``, refused (``ValueError``) unless it holds a ``task`` run."""
    checkpoint = load_checkpoint(path)
    check_task(checkpoint, task, path)
    return checkpoint


def export_detnet(checkpoint_path: Path | None, variant: str, out: Path, uv_source: str = "heatmaps") -> float:
    """Export a trained DetNet checkpoint, or an untrained ``variant`` when ``checkpoint_path`` is None.

    Parity is checked on the sample clip's hand crops for a trained net, on random noise for an untrained one.
    A ``mediapipe`` DetNet also outputs its presence and handedness (``DETNET_HEAD_OUTPUTS``) and reads its joints
    as ``uv_source`` says (``landmark_detnet.UV_SOURCES``); the file states the variant's crop framing (``crop.*``).
    """
    if checkpoint_path is None:
        torch.manual_seed(0)
        config = DetNetConfig(variant=variant)
        detnet = build_detnet(config)
        details = provenance({"source": "untrained: random initialisation, seed 0"}, {"variant": variant}, {})
        framing = variant_framing(variant)
        example = torch.rand(2, framing.size, framing.size, 3, generator=torch.Generator().manual_seed(0)) * 255.0
    else:
        checkpoint = _task_checkpoint(checkpoint_path, "detnet")
        config = DetNetConfig(**checkpoint["model_config"])
        detnet = build_detnet(config)
        detnet.load_state_dict(checkpoint["model"])
        details = provenance(checkpoint["data"], _training_config(checkpoint), checkpoint["metrics"])
        framing = variant_framing(config.variant)
        example = sample_hand_crops(framing)
    heads = isinstance(detnet, LandmarkDetNet)
    graph = LandmarkDetNetInference(detnet, uv_source) if heads else DetNetInference(detnet)
    outputs = [*DETNET_OUTPUTS, *DETNET_HEAD_OUTPUTS] if heads else list(DETNET_OUTPUTS)
    metadata = {**detnet_contract(framing, heads), **framing.metadata(), **details}
    if heads:
        metadata["readout.uv_source"] = uv_source
        metadata["source"] = json.dumps(source_provenance(SOURCE_MODEL), sort_keys=True)
        metadata["licence"] = "Apache-2.0: the trunk and kept heads are MediaPipe's (assets/NOTICE)"
    return export_onnx(graph, example, out, "images", outputs, metadata, parity=readout_parity)


PARITY_FRAMES = FrameRange(step=45)
"""The frames of the bundled sample clip (0 and 45) whose hand crops a trained DetNet's export is checked on."""


def sample_hand_crops(framing: CropFraming | None = None) -> torch.Tensor:
    """``(2, S, S, 3)`` float32 RGB 0–255: the bundled sample clip's frames 0 and 45, each cropped as the tracker
    frames its ground-truth 2D joints for a DetNet reading ``framing``'s crops (the 128 px kind by default).

    A trained DetNet is sure that random noise holds no hand: run 11's maps there peak at ~3e-4, so flat that
    float rounding alone moved the read-out's uv by up to 0.15 px between torch and onnxruntime. On these crops
    its peaks are ~0.3 and the two read-outs agree to 1e-6 (``readout_parity``), so an export fault cannot hide.
    """
    truth = CaptureResult.load(asset_path(SAMPLE_TRUTH))
    framing, min_size = framing or CropFraming(), TrackerSettings().min_size
    crops = [
        framed_box(truth.joints_uv[frame.index], framing, min_size).extract(frame.image)
        for frame in open_frame_source(asset_path(SAMPLE_CLIP), PARITY_FRAMES).frames()
    ]
    return torch.from_numpy(np.stack(crops).astype(np.float32))


UV_PARITY_SCALE = 500.0
"""``readout_parity`` counts uv differences (crop pixels) divided by this: with the export's 1e-4 tolerance, uv
may differ by 0.05 px. Where a peak is low and flat, as a trained net's maps are on random noise (peaks ~1e-3),
float rounding moves the read-out's weighted mean by hundredths of a pixel (0.025 px seen with run 6's weights on
8 noise crops, 0.15 px with run 11's): so a trained net is checked on hand crops (``sample_hand_crops``)."""

XYZ_PARITY_SCALE = 10.0
"""``readout_parity`` counts xyz differences (wrist → middle-MCP lengths) divided by this: xyz may differ by
1e-3 of that bone (under 0.1 mm). The same low, flat peaks move the read-out's weighted mean of the location
maps by ~1.5e-4 (run 6's weights on noise)."""


def readout_parity(expected: Sequence[np.ndarray], actual: Sequence[np.ndarray]) -> float:
    """Parity of DetNet's read-out, robust to argmax near-ties.

    The peak value (confidence) must agree everywhere. Where two heatmap cells are within float
    rounding of each other (maps are flat on the export's noise example) torch and onnxruntime may pick
    different ones, which moves that joint's windowed mean by up to a cell; so uv and xyz (their differences
    divided by ``UV_PARITY_SCALE`` and ``XYZ_PARITY_SCALE``) count by the joint at the 90th percentile of
    the worst difference per joint: a tenth of the joints may tie, an export fault that moves most of them
    cannot hide.
    """
    (uv, xyz, confidence, *heads), (uv_ort, xyz_ort, confidence_ort, *heads_ort) = expected, actual
    per_joint = np.maximum(
        np.abs(uv - uv_ort).max(axis=-1) / UV_PARITY_SCALE, np.abs(xyz - xyz_ort).max(axis=-1) / XYZ_PARITY_SCALE
    )
    probabilities = [float(np.max(np.abs(a - b))) for a, b in zip(heads, heads_ort, strict=True)]
    return max(float(np.max(np.abs(confidence - confidence_ort))), float(np.quantile(per_joint, 0.9)), *probabilities)


def _training_config(checkpoint: dict) -> dict:
    return {"model": checkpoint["model_config"], "loop": checkpoint["loop_config"], "step": checkpoint["step"]}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", choices=("iknet", "detnet"))
    parser.add_argument("--checkpoint", type=Path)
    parser.add_argument("--untrained", action="store_true", help="detnet only: export a randomly initialised model")
    parser.add_argument("--variant", default="lite", help="detnet only, with --untrained: lite, paper or mediapipe")
    parser.add_argument(
        "--uv-source", choices=UV_SOURCES, default="heatmaps", help="mediapipe DetNet: where its joints are read"
    )
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--evaluation", type=Path, help="iknet only: evaluate_iknet --json output to embed")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
    if args.out.is_dir():
        parser.error(f"{args.out}: is a folder; --out names the .onnx file")
    if args.model == "iknet" and args.checkpoint is None:
        parser.error("iknet needs --checkpoint")
    if args.model == "detnet" and ((args.checkpoint is None) != args.untrained or args.evaluation):
        parser.error("detnet needs exactly one of --checkpoint and --untrained, and takes no --evaluation")
    try:
        if args.model == "iknet":
            evaluation = read_evaluation(args.evaluation) if args.evaluation else None
            error = export_iknet(args.checkpoint, args.out, evaluation)
        else:
            error = export_detnet(args.checkpoint, args.variant, args.out, args.uv_source)
    except (OSError, ValueError) as problem:  # an unreadable or wrong checkpoint or evaluation, a variant
        parser.error(f"{problem}")
    log.info("wrote %s; onnxruntime vs torch max abs diff %.2g", args.out, error)


if __name__ == "__main__":
    main()
