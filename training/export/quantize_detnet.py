"""Static int8 quantisation of a DetNet ONNX file, calibrated on crops framed as it reads them.

    python -m training.export.quantize_detnet --onnx assets/models/detnet.onnx --data-dir RENDERS \
        --backgrounds BACKGROUNDS --out assets/models/detnet_int8.onnx [--samples 128] [--seed 0] \
        [--bias-correction SAMPLES] [--fine-tune STEPS [--fine-tune-checkpoint PATH]]

onnxruntime's static quantisation (``quantize_static``) in the QDQ format: weights int8 per output channel,
activations uint8 with ranges from the ``CALIBRATION_PERCENTILE`` th percentile of their values on the calibration
crops (of the ways measured, the one that lost least PCK on held-out renders: model card, "``detnet_int8.onnx``").
Every operator onnxruntime can quantise is, except (``float_nodes``):

- the sigmoids and the read-out computed from them: quantised, their probabilities (heatmaps, presence,
  handedness) come in steps of 1/255, heatmap cells tie at the peak and a crop's confidence can be 0, which the
  capture reads as a frame it could not read. The delta and location heads' 3 × 3 convolutions, which read the
  heatmaps among their features, are quantised all the same (``_head_feature_nodes``); the read-out is rewired to
  the float heatmaps past the pair the quantiser puts on them (``_read_float_between_float_nodes``);
- the network's tail, the dense layers and the last ``FLOAT_TAIL_CONVS`` convolutions on the smallest map, which
  the presence and handedness heads read: quantised, it turned the one-hand sample's right hand into a left one
  after 20 frames in a two-hand capture (19 right, 51 left frames).

Optionally (``correction_crops``, ``--bias-correction``), each convolution's bias is then corrected by its mean error
against the float model (``bias_correction.py``; the heatmaps' on their peak, the joints' confidence). Then
(``fine_tune_batches``, ``--fine-tune``) the int8 weights can be fine-tuned under their own rounding to give the
float model's maps, the activations' scales fixed (``quantization_aware.py``). On 384 held-out renders read as the
capture reads them, the int8 joints lie 2.5 px from the float model's uncorrected, 2.0 px corrected and 1.8 px
corrected and fine-tuned for 800 batches, which is how the shipped file was made (model card, its command).

The first int8 file (neither corrected nor fine-tuned) read joints less smoothly in its input than the float one: a
clip's right-hand capture and its mirror's left-hand one, whose crops differ by OpenCV's 1/32 px rounding, differed
by 2.3 px median and 15 px at the 95th percentile (the float model: 0.05 and 3.2 px).

The command line calibrates on ``--samples`` renders of the training split composited over the training backgrounds
(``TRAIN_BACKGROUNDS``), cropped as the model's framing says, and with ``--bias-correction`` corrects the biases on
that many others (drawn with the next seed); the held-out renders and backgrounds stay for the evaluation.

The quantised file keeps the source's metadata (its contract, so a capture takes it as it takes the source; its
``metrics`` are the float model's) and adds ``quantization``: the method, the nodes kept float, the source file's
sha256 and a summary of the calibration crops. Before the file is written, both models read the calibration crops
and their mean uv distance (crop pixels, over the crops and the 21 joints) is logged and bounded by
``tolerance_px``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import shutil
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import onnx

from addon.core.atomic import replacing
from addon.inference.runners import DetNetRunner
from training.export.bias_correction import correct_biases
from training.export.qdq_graph import tensor_producers
from training.export.quantization_aware import FineTuneSettings, fine_tune, write_weights

log = logging.getLogger(__name__)

CALIBRATION_PERCENTILE = 99.999
"""Activation ranges: this percentile of each tensor's values on the calibration crops (and 100 minus it)."""
CALIBRATION_BATCH = 8
"""Calibration crops per onnxruntime call."""
FLOAT_TAIL_CONVS = 4
"""How many of the last convolutions on the smallest map stay float (module docstring)."""
DEFAULT_TOLERANCE_PX = 4.0
"""Largest mean uv distance between the int8 and the float model on the calibration crops, crop pixels, before the
quantised file is refused (the first shipped file's: 2.5 px on 128 renders of 224 px, where PCK@0.1 allows 18 px)."""


FINE_TUNE_BATCH = 16
"""Crops per step of the command line's fine-tune."""
FINE_TUNE_NEGATIVES = 0.1
"""Share of the fine-tune's crops without a hand (its confidences on them are held to the float model's too)."""


class QuantizationParityError(RuntimeError):
    """The quantised model's uv differs from the float model's by more than the tolerance."""


def float_nodes(model: onnx.ModelProto) -> list[str]:
    """Names of the nodes of ``model`` that stay float (module docstring): every ``Sigmoid`` and every node computed
    from one (the read-out) but the heads' feature convolutions (``_head_feature_nodes``), every ``Gemm``, and the
    last ``FLOAT_TAIL_CONVS`` ``Conv`` nodes (graph order) whose output map has the smallest side of any conv's."""
    inferred = onnx.shape_inference.infer_shapes(model)
    nodes = list(inferred.graph.node)
    sides = {}
    for value in list(inferred.graph.value_info) + list(inferred.graph.output):
        dims = value.type.tensor_type.shape.dim
        if len(dims) == 4 and dims[2].HasField("dim_value"):
            sides[value.name] = dims[2].dim_value
    convs = [node for node in nodes if node.op_type == "Conv" and node.output[0] in sides]
    smallest = min(sides[node.output[0]] for node in convs)
    tail = [node.name for node in convs if sides[node.output[0]] == smallest][-FLOAT_TAIL_CONVS:]
    derived: set[str] = set()
    kept: list[str] = []
    for node in nodes:  # graph order is topological: a node's inputs are made before it
        if node.op_type == "Sigmoid" or derived.intersection(node.input):
            derived.update(node.output)
            kept.append(node.name)
        elif node.op_type == "Gemm" or node.name in tail:
            kept.append(node.name)
    heads = _head_feature_nodes(nodes, derived)
    return [name for name in kept if name not in heads]


def _head_feature_nodes(nodes: list[onnx.NodeProto], derived: set[str]) -> set[str]:
    """The nodes computed from a sigmoid that are quantised all the same: each convolution wider than 1 × 1 that
    reads the heatmaps among its features (DetNet's delta and location heads begin with one), the ``Concat`` that
    joins its input and the ``Relu`` after it. The maps these heads write come from 1 × 1 convolutions after them,
    which stay float, as the heatmaps do. Quantised, the two 3 × 3 convolutions leave the joints' uv as they were
    (the read-out's heatmaps do not change), move the 3D EPE on held-out renders by 0.01 mm and take about a fifth
    off DetNet's time (model card)."""
    producers = {output: node for node in nodes for output in node.output}
    heads: set[str] = set()
    for node in nodes:
        kernel = next((list(a.ints) for a in node.attribute if a.name == "kernel_shape"), [1])
        if node.op_type != "Conv" or max(kernel) <= 1 or not derived.intersection(node.input):
            continue
        heads.add(node.name)
        joined = producers.get(node.input[0])
        if joined is not None and joined.op_type == "Concat":
            heads.add(joined.name)
        heads.update(after.name for after in nodes if after.op_type == "Relu" and node.output[0] in after.input)
    return heads


def _read_float_between_float_nodes(model: onnx.ModelProto, kept_float: set[str]) -> None:
    """Rewire each float node that reads a float node's output through a Quantize → Dequantize pair to that output.

    onnxruntime's quantiser gives a tensor that any quantised node reads one Q/DQ pair and moves every reader onto
    it, the float ones too: the heatmaps, which the heads' quantised convolutions read, would reach the read-out in
    steps of 1/255 (module docstring). Readers that are quantised keep the pair."""
    producers = tensor_producers(model.graph)
    float_source: dict[str, str] = {}
    for node in model.graph.node:
        if node.op_type != "DequantizeLinear" or node.input[0] not in producers:
            continue
        quantize = producers[node.input[0]]
        source = producers.get(quantize.input[0]) if quantize.op_type == "QuantizeLinear" else None
        if source is not None and source.name in kept_float:
            float_source[node.output[0]] = quantize.input[0]
    for node in model.graph.node:
        if node.name in kept_float:
            node.input[:] = [float_source.get(name, name) for name in node.input]


def _batches(crops: np.ndarray) -> Iterator[dict[str, np.ndarray]]:
    """The crops in batches of ``CALIBRATION_BATCH``, the last one filled up from the first crops (the calibration
    stacks every batch's activations, so all must have one size)."""
    count = -(-len(crops) // CALIBRATION_BATCH) * CALIBRATION_BATCH
    filled = np.resize(crops, (count, *crops.shape[1:]))
    for start in range(0, count, CALIBRATION_BATCH):
        yield {"images": filled[start : start + CALIBRATION_BATCH].astype(np.float32)}


def quantize_detnet(
    source: Path,
    out: Path,
    crops: np.ndarray,
    calibration: dict[str, Any],
    tolerance_px: float = DEFAULT_TOLERANCE_PX,
    correction_crops: np.ndarray | None = None,
    fine_tune_batches: Callable[[int], np.ndarray] | None = None,
    fine_tune_settings: FineTuneSettings = FineTuneSettings(),  # noqa: B008 (frozen, so a shared default is safe)
    fine_tune_checkpoint: Path | None = None,
) -> float:
    """Write ``source`` quantised to int8 at ``out`` (module docstring) and return the uv distance it was checked by.

    Args:
        source: a float DetNet ``.onnx``.
        crops: ``(N, S, S, 3)`` uint8 RGB calibration crops, framed as ``source`` reads them.
        calibration: a JSON-able summary of where the crops came from, for the metadata.
        tolerance_px: the largest mean uv distance between the two models on ``crops``, crop pixels.
        correction_crops: ``(M, S, S, 3)`` uint8 RGB crops to correct the biases on (module docstring; by default
            none: not corrected).
        fine_tune_batches: step → its ``(B, S, S, 3)`` float32 crops, for a quantisation-aware fine-tune (module
            docstring; by default none: not fine-tuned) after any bias correction (from its biases); a resume
            checks that ``calibration``'s ``renders``, ``backgrounds`` and ``fine_tune`` (batch, seed) are its run's.
        fine_tune_settings: its steps and learning rate.
        fine_tune_checkpoint: where the fine-tune keeps its state, so that a stopped run goes on (outside the
            repository).

    Raises:
        QuantizationParityError: the distance exceeds ``tolerance_px`` (nothing is written).
    """
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Crops(CalibrationDataReader):
        def __init__(self) -> None:
            self.batches = _batches(crops)

        def get_next(self) -> dict[str, np.ndarray] | None:
            return next(self.batches, None)

    metadata = {prop.key: prop.value for prop in onnx.load(source, load_external_data=False).metadata_props}
    method = {
        "format": "QDQ",
        "weights": "int8 per output channel",
        "activations": f"uint8, percentile {CALIBRATION_PERCENTILE} ranges",
        "tool": "onnxruntime.quantization.quantize_static",
    }
    with tempfile.TemporaryDirectory() as folder:
        prepared, quantized = Path(folder) / "prepared.onnx", Path(folder) / "quantized.onnx"
        quant_pre_process(str(source), str(prepared), skip_symbolic_shape=True)
        kept_float = float_nodes(onnx.load(prepared))
        quantize_static(
            str(prepared),
            str(quantized),
            Crops(),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.Percentile,
            nodes_to_exclude=kept_float,
            extra_options={"CalibPercentile": CALIBRATION_PERCENTILE},
        )
        model = onnx.load(quantized)
        _read_float_between_float_nodes(model, set(kept_float))
        if correction_crops is not None:
            correct_biases(model, onnx.load(prepared), correction_crops.astype(np.float32))
            method["bias_correction"] = (
                f"empirical, per output channel, the heatmaps' on their peak; {len(correction_crops)} crops"
            )
        if fine_tune_batches is not None:
            tuned = fine_tune(
                model,
                onnx.load(prepared),
                fine_tune_batches,
                fine_tune_settings,
                fine_tune_checkpoint,
                lambda step, terms: log.info("fine-tune step %d: %s", step, _terms(terms)),
                {key: calibration.get(key) for key in ("renders", "backgrounds", "fine_tune")},
            )
            model = write_weights(model, tuned)
            method["fine_tune"] = (
                f"quantisation-aware, activation scales fixed; {fine_tune_settings.steps} batches, Adam at "
                f"{fine_tune_settings.learning_rate:g}; the float model's heatmaps, location maps, uv, presence and "
                "handedness as targets"
            )
        metadata["quantization"] = json.dumps(
            {**method, "float_nodes": kept_float, "source_sha256": _sha256(source), "calibration": calibration},
            sort_keys=True,
        )
        del model.metadata_props[:]
        onnx.helper.set_model_props(model, metadata)
        onnx.save_model(model, quantized)
        distance = _uv_distance(source, quantized, crops)
        if distance > tolerance_px:
            raise QuantizationParityError(
                f"{out}: the int8 model's uv is {distance:.2f} px from {source}'s on the calibration crops "
                f"(mean; > {tolerance_px:g})"
            )
        out.parent.mkdir(parents=True, exist_ok=True)
        with replacing(out) as staged:  # beside ``out``: the temporary folder may be on another file system
            shutil.copyfile(quantized, staged)
    log.info("wrote %s (mean uv distance from the float model %.2f px)", out, distance)
    return distance


def _uv_distance(source: Path, quantized: Path, crops: np.ndarray) -> float:
    """The mean over ``crops`` and joints of the uv distance between the two models, crop pixels."""
    float_uv, int8_uv = (DetNetRunner(path, threads=0)(crops).uv for path in (source, quantized))
    return float(np.linalg.norm(float_uv - int8_uv, axis=-1).mean())


def _terms(terms: dict[str, float]) -> str:
    return ", ".join(f"{name} {value:.4f}" for name, value in terms.items())


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def rendered_crops(
    data_dirs: Sequence[Path], backgrounds: Path, source: Path, samples: int, seed: int
) -> tuple[np.ndarray, dict[str, Any]]:
    """``samples`` renders of ``data_dirs`` over the training backgrounds, cropped as ``source`` reads, as
    ``(samples, S, S, 3)`` uint8, and their summary (folder names, counts, seed; no machine paths)."""
    from training.data.backgrounds import TRAIN_BACKGROUNDS, BackgroundPool
    from training.data.render_dataset import RenderedHandDataset

    framing = DetNetRunner(source).framing
    pool = BackgroundPool.from_folder(backgrounds, TRAIN_BACKGROUNDS)
    dataset = RenderedHandDataset(data_dirs, pool, augment=None, framing=framing)
    generator = np.random.default_rng(seed)
    indices = generator.choice(len(dataset), size=min(samples, len(dataset)), replace=False)
    crops = np.stack([dataset.sample(int(index), generator)["images"] for index in indices])
    summary = {
        "renders": [folder.name for folder in data_dirs],
        "backgrounds": list(TRAIN_BACKGROUNDS),
        "samples": len(crops),
        "seed": seed,
    }
    return crops, summary


def fine_tune_batches(
    data_dirs: Sequence[Path], backgrounds: Path, source: Path, batch_size: int, seed: int
) -> Callable[[int], np.ndarray]:
    """Step ``k`` → its ``(batch_size, S, S, 3)`` float32 training crops of ``data_dirs`` over the training
    backgrounds, drawn with the generator seeded ``(seed, k)`` (a resumed run gets the batches it would have had),
    as DetNet trains on them (turned about upright where ``source`` reads upright crops, jittered, occluded, a tenth
    without a hand: ``FINE_TUNE_NEGATIVES``), for ``quantize_detnet``'s fine-tune."""
    from training.data.augment import UPRIGHT_AUGMENT, AugmentConfig
    from training.data.backgrounds import TRAIN_BACKGROUNDS, BackgroundPool
    from training.data.render_dataset import RenderedHandDataset

    framing = DetNetRunner(source).framing
    pool = BackgroundPool.from_folder(backgrounds, TRAIN_BACKGROUNDS)
    augment = UPRIGHT_AUGMENT if framing.upright else AugmentConfig()
    dataset = RenderedHandDataset(
        data_dirs, pool, augment=augment, framing=framing, negative_fraction=FINE_TUNE_NEGATIVES
    )

    def batch_of_step(step: int) -> np.ndarray:
        batch = dataset.batch(np.random.default_rng((seed, step)), batch_size)
        return np.ascontiguousarray(batch["images"].numpy(), dtype=np.float32)

    return batch_of_step


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--onnx", type=Path, required=True, help="the float DetNet to quantise")
    parser.add_argument("--data-dir", type=Path, action="append", required=True, help="rendered shards (repeatable)")
    parser.add_argument("--backgrounds", type=Path, required=True, help="the background folder")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--samples", type=int, default=128, help="calibration crops")
    parser.add_argument(
        "--bias-correction", type=int, default=0, metavar="SAMPLES", help="correct the biases on this many crops"
    )
    parser.add_argument(
        "--fine-tune", type=int, default=0, metavar="STEPS", help="quantisation-aware fine-tune for this many batches"
    )
    parser.add_argument("--fine-tune-batch", type=int, default=FINE_TUNE_BATCH, help="crops per fine-tune step")
    parser.add_argument("--fine-tune-rate", type=float, default=FineTuneSettings.learning_rate)
    parser.add_argument(
        "--fine-tune-checkpoint", type=Path, help="the fine-tune's state, outside the repository (a run resumes it)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tolerance-px", type=float, default=DEFAULT_TOLERANCE_PX)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    crops, summary = rendered_crops(args.data_dir, args.backgrounds, args.onnx, args.samples, args.seed)
    correction = None
    if args.bias_correction > 0:
        correction, drawn = rendered_crops(
            args.data_dir, args.backgrounds, args.onnx, args.bias_correction, args.seed + 1
        )
        summary["bias_correction"] = {key: drawn[key] for key in ("samples", "seed")}
    batches = None
    if args.fine_tune > 0:
        batches = fine_tune_batches(args.data_dir, args.backgrounds, args.onnx, args.fine_tune_batch, args.seed + 2)
        summary["fine_tune"] = {"batch": args.fine_tune_batch, "seed": args.seed + 2, "negatives": FINE_TUNE_NEGATIVES}
    settings = FineTuneSettings(steps=args.fine_tune, learning_rate=args.fine_tune_rate)
    quantize_detnet(
        args.onnx, args.out, crops, summary, args.tolerance_px, correction, batches, settings, args.fine_tune_checkpoint
    )


if __name__ == "__main__":
    main()
