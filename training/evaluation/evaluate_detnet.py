"""Evaluate a DetNet ONNX model on held-out hand crops: 2D PCK, 3D PCK curve, AUC, mean errors, confidence.

    .venv/bin/python -m training.evaluation.evaluate_detnet --onnx assets/models/detnet.onnx \\
        --data-dir renders/test --backgrounds backgrounds [--samples 2000] [--seed 0] [--crop-views 5] \\
        [--out evaluation/detnet]

Instead of ``--data-dir`` (rendered shards, composited over the held-out ``TEST_BACKGROUNDS`` of
``--backgrounds``), ``--freihand ROOT`` or ``--rhd ROOT`` evaluates on a research dataset the user has
(``training.data.hand_datasets``; ``--split evaluation`` by default). The model runs through the product's
``DetNetRunner``, so the shipped graph and its contract checks are what is measured. ``--crop-views N`` measures
what a capture with ``N`` views reads instead (``addon.inference.crop_views``: the median over the crop and its
turned, zoomed copies; the confidence stays the crop's own); the default, 1, is the model alone.

Each sample is the evaluation crop: the crop the model's framing (``crop.*`` metadata) puts around its ground-truth
2D joints (for the 128 px variants the square 1.3 × their box, for the MediaPipe-trunk one 1.6 × it, upright). With
``--samples N`` a seeded choice of ``N`` samples is evaluated (all of them by default); sample ``i`` draws its
randomness (the rendered set's background) from ``np.random.default_rng((seed, i))``, so a run is
deterministic given ``--seed``. The figures are ``detnet_metrics``' (2D and 3D PCK, AUC, mean errors, per joint,
and over the occluded and the other joints where the data marks them); on rendered data the confidence is also read
on as many crops of the same held-out backgrounds without a hand (``RenderedHandDataset.background_sample``; crop
``i`` draws from ``default_rng((seed, 1, i))``), to see how well it tells hands from no hand.

``--out FOLDER`` writes ``metrics.json`` (all figures and the settings: model sha256, data, sample count, seed),
``pck_3d.png`` (the 3D PCK curves, AUC in the legend) and ``metrics.md`` (tables for the model card); the
headline table (and on rendered data the confidence line) is printed either way.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from matplotlib.figure import Figure

from addon.core.crop_framing import CropFraming
from addon.core.errors import HandMocapError
from addon.core.skeleton import JOINT_NAMES, ROOT_JOINT
from addon.inference.crop_views import CROP_VIEW_COUNTS, CROP_VIEWS, detect_views
from addon.inference.runners import Detections, DetNetRunner

from ..data.backgrounds import TEST_BACKGROUNDS, BackgroundPool
from ..data.hand_datasets import FreiHandDataset, RhdDataset
from ..data.render_dataset import BOX_MARGIN, RenderedHandDataset, render_split
from .detnet_metrics import (
    AUC_THRESHOLDS_MM,
    CONFIDENCE_PERCENTILES,
    PCK_2D_FRACTIONS,
    PCK_3D_THRESHOLDS_MM,
    box_side_px,
    compute_metrics,
    confidence_metrics,
)

log = logging.getLogger(__name__)

CHUNK = 256
"""Crops loaded and run per step (bounds memory; the runner batches further)."""
LABEL_KEYS = ("uv", "xyz", "visible", "has_3d", "bone_m", "occluded")


class HandSamples(Protocol):
    """A dataset of evaluation crops (``RenderedHandDataset``, ``FreiHandDataset``, ``RhdDataset``)."""

    def __len__(self) -> int: ...

    def sample(self, index: int, generator: np.random.Generator) -> dict[str, np.ndarray]: ...


# --- running the model -------------------------------------------------------------------------------------------


def sample_indices(size: int, samples: int | None, seed: int) -> np.ndarray:
    """Sorted indices of the evaluated samples: all ``size``, or a seeded choice of ``samples`` of them."""
    if samples is None or samples >= size:
        return np.arange(size)
    return np.sort(np.random.default_rng(seed).choice(size, samples, replace=False))


def predict(
    detect: Callable[[np.ndarray], Detections], dataset: HandSamples, indices: np.ndarray, seed: int
) -> dict[str, np.ndarray]:
    """Labels (``LABEL_KEYS``) and DetNet's ``uv_predicted`` / ``xyz_predicted`` / ``confidence_predicted`` of the
    samples at ``indices``.

    Crops are loaded ``CHUNK`` at a time; sample ``i`` gets the generator ``default_rng((seed, i))``. A sample
    without ``occluded`` counts as having no occluded joint.
    """
    parts: list[dict[str, np.ndarray]] = []
    for start in range(0, len(indices), CHUNK):
        samples = [
            dataset.sample(int(i), np.random.default_rng((seed, int(i)))) for i in indices[start : start + CHUNK]
        ]
        for sample in samples:
            sample.setdefault("occluded", np.zeros(len(JOINT_NAMES), dtype=bool))
        detections = detect(np.stack([sample["images"] for sample in samples]))
        part = {key: np.stack([sample[key] for sample in samples]) for key in LABEL_KEYS}
        parts.append(
            {
                **part,
                "uv_predicted": detections.uv,
                "xyz_predicted": detections.xyz,
                "confidence_predicted": detections.confidence,
            }
        )
    return {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}


def background_confidence(
    detect: Callable[[np.ndarray], Detections], dataset: RenderedHandDataset, count: int, seed: int
) -> np.ndarray:
    """DetNet's ``(count, 21)`` confidence on crops without a hand; crop ``i`` draws from
    ``default_rng((seed, 1, i))``."""
    parts = []
    for start in range(0, count, CHUNK):
        crops = [
            dataset.background_sample(np.random.default_rng((seed, 1, i)))["images"]
            for i in range(start, min(start + CHUNK, count))
        ]
        parts.append(detect(np.stack(crops)).confidence)
    return np.concatenate(parts)


def sha256(path: Path) -> str:
    """Hex SHA-256 of the file at ``path`` (read in 1 MiB blocks)."""
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# --- reporting ---------------------------------------------------------------------------------------------------


def _cell(value: float | None, scale: float = 1.0, digits: int = 2) -> str:
    return "–" if value is None else f"{value * scale:.{digits}f}"


def headline_table(metrics: dict[str, Any]) -> str:
    """Markdown table: one row per joint group (all, unoccluded, occluded), the 2D and 3D headline figures."""
    pck_columns = " | ".join(f"2D PCK@{fraction:g}" for fraction in PCK_2D_FRACTIONS)
    lines = [
        f"| joints | {pck_columns} | 2D error (px) | 3D EPE (mm) | 3D AUC 20–50 mm |",
        "|---" * (4 + len(PCK_2D_FRACTIONS)) + "|",
    ]
    for group, figures_2d in metrics["2d"].items():
        figures_3d = metrics["3d"][group] or {}
        pcks = [None if figures_2d is None else figures_2d["pck"][f"{f:g}"] for f in PCK_2D_FRACTIONS]
        cells = [_cell(value, 100.0, 1) + ("" if value is None else " %") for value in pcks]
        error_2d = None if figures_2d is None else figures_2d["mean_error_px"]
        cells += [_cell(error_2d), _cell(figures_3d.get("mean_error_mm")), _cell(figures_3d.get("auc_20_50"), digits=3)]
        lines.append(f"| {group} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def per_joint_table(metrics: dict[str, Any]) -> str:
    """Markdown table of each joint's mean 2D (crop px) and 3D (mm) error."""
    lines = ["| joint | 2D error (px) | 3D error (mm) |", "|---|---|---|"]
    for name in JOINT_NAMES:
        lines.append(
            f"| {name} | {_cell(metrics['per_joint_2d_px'][name])} | {_cell(metrics['per_joint_3d_mm'][name])} |"
        )
    return "\n".join(lines)


def markdown_report(report: dict[str, Any]) -> str:
    """``metrics.md``: what was evaluated, the headline table, the per-joint table and (rendered data) the
    confidence line."""
    settings = report["settings"]
    source = settings["data"]
    summary = (
        f"DetNet `{Path(settings['onnx']).name}` (sha256 `{settings['onnx_sha256'][:12]}…`) on {source['dataset']} "
        f"({', '.join(source['paths'])}): {settings['samples']} of {settings['dataset_size']} samples, seed "
        f"{settings['seed']}, {len(settings['crop_views'])} crop views. 2D on {settings['crop_px']} px crops of "
        f"{settings['crop_margin']:g}× the joint box{', upright' if settings['upright'] else ''}, PCK of "
        f"{settings['box_margin']:g}× it; 3D root-relative "
        "(middle MCP), in mm by the true wrist → middle-MCP length."
    )
    tables = (headline_table(report["metrics"]), per_joint_table(report["metrics"]))
    confidence = report["metrics"].get("confidence")
    lines = () if confidence is None else (confidence_line(confidence),)
    return "\n\n".join((summary, *tables, *lines)) + "\n"


def confidence_line(confidence: dict[str, Any]) -> str:
    """One sentence of ``confidence_metrics``' figures."""

    def spread(group: dict[str, Any]) -> str:
        low, middle, high = (group[f"p{q}"] for q in CONFIDENCE_PERCENTILES)
        return f"median {middle:.3f} (5–95 %: {low:.3f}–{high:.3f}) over {group['crops']} crops"

    return (
        f"Mean joint confidence: hand crops {spread(confidence['hand'])}; crops without a hand "
        f"{spread(confidence['background'])}; P(hand crop more confident) = {confidence['separation']:.3f}."
    )


def plot_pck(metrics: dict[str, Any], path: Path) -> None:
    """``pck_3d.png``: 3D PCK against the threshold (0 … 50 mm) for each joint group, AUC 20–50 in the legend."""
    figure = Figure(figsize=(6.0, 4.0), dpi=120)
    axes = figure.add_subplot()
    for group, figures in metrics["3d"].items():
        if figures is not None:
            axes.plot(
                PCK_3D_THRESHOLDS_MM, figures["pck_curve"], label=f"{group} (AUC 20–50 mm {figures['auc_20_50']:.3f})"
            )
    axes.axvspan(AUC_THRESHOLDS_MM[0], AUC_THRESHOLDS_MM[-1], color="0.92", zorder=0)
    axes.set(xlim=(0.0, PCK_3D_THRESHOLDS_MM[-1]), ylim=(0.0, 1.0), xlabel="threshold (mm)", ylabel="3D PCK")
    axes.grid(alpha=0.3)
    axes.legend(loc="lower right")
    figure.tight_layout()
    figure.savefig(path)


def write_report(report: dict[str, Any], out: Path) -> None:
    """``metrics.json``, ``pck_3d.png`` and ``metrics.md`` in ``out`` (created if needed)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(report, indent=2) + "\n")
    plot_pck(report["metrics"], out / "pck_3d.png")
    (out / "metrics.md").write_text(markdown_report(report))


# --- command line ------------------------------------------------------------------------------------------------


def _research_set(name: str, root: Path, split: str) -> dict[str, Any]:
    return {"dataset": name, "paths": [str(root)], "split": split}


def open_dataset(args: argparse.Namespace, framing: CropFraming | None = None) -> tuple[HandSamples, dict[str, Any]]:
    """The dataset the arguments name, cropped as ``framing`` says (the 128 px kind by default), and its
    description for the settings."""
    framing = framing or CropFraming()
    if args.freihand is not None:
        dataset = FreiHandDataset(args.freihand, args.split, framing)
        return dataset, _research_set("freihand", args.freihand, args.split)
    if args.rhd is not None:
        return RhdDataset(args.rhd, args.split, framing), _research_set("rhd", args.rhd, args.split)
    backgrounds = BackgroundPool.from_folder(args.backgrounds, TEST_BACKGROUNDS)
    backgrounds.procedural_fraction = 0.0  # held-out photos only: training also draws procedural fills
    description = {
        "dataset": "rendered",
        "paths": [str(path) for path in args.data_dir],
        "backgrounds": str(args.backgrounds),
        "background_names": list(TEST_BACKGROUNDS),
    }
    for folder in args.data_dir:
        if render_split(folder) == "train":
            log.warning("%s: renders of the training split; these figures are not held out", folder)
    return RenderedHandDataset(args.data_dir, backgrounds, augment=None, framing=framing), description


def evaluate(
    runner: DetNetRunner,
    dataset: HandSamples,
    description: dict[str, Any],
    samples: int | None,
    seed: int,
    crop_views: int = 1,
) -> dict[str, Any]:
    """``{"settings": …, "metrics": …}`` of the model ``runner`` runs on ``dataset`` (cropped as the model's framing
    says; see the module docstring), read through the first ``crop_views`` of ``CROP_VIEWS``."""
    onnx, framing = runner.path, runner.framing
    views = CROP_VIEWS[:crop_views]
    detect = partial(detect_views, runner, views=views)

    indices = sample_indices(len(dataset), samples, seed)
    log.info("evaluating %s on %d of %d samples, %d crop views", onnx, len(indices), len(dataset), crop_views)
    labels = predict(detect, dataset, indices, seed)
    metrics = compute_metrics(labels, box_side_px(framing))
    if isinstance(dataset, RenderedHandDataset):
        without_hand = background_confidence(detect, dataset, len(indices), seed)
        metrics["confidence"] = confidence_metrics(labels["confidence_predicted"], without_hand)
    metadata = runner.session.get_modelmeta().custom_metadata_map
    settings = {
        "onnx": str(onnx),
        "onnx_sha256": sha256(onnx),
        "training_commit": metadata.get("training_commit"),
        "data": description,
        "samples": len(indices),
        "dataset_size": len(dataset),
        "seed": seed,
        "crop_views": [[view.angle_degrees, view.zoom] for view in views],
        "crop_px": framing.size,
        "crop_margin": framing.box_scale,
        "upright": framing.upright,
        "box_margin": BOX_MARGIN,
        "pck_2d_fractions": list(PCK_2D_FRACTIONS),
        "pck_3d_thresholds_mm": PCK_3D_THRESHOLDS_MM.tolist(),
        "auc_thresholds_mm": AUC_THRESHOLDS_MM.tolist(),
        "root_joint": JOINT_NAMES[ROOT_JOINT],
        "scale": "true wrist-middle MCP length (bone_m) x 1000",
    }
    return {"settings": settings, "metrics": metrics}


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--onnx", type=Path, required=True, help="an exported detnet.onnx")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--data-dir", type=Path, action="append", help="a folder of rendered shards (repeatable)")
    source.add_argument("--freihand", type=Path, help="a FreiHAND root (training/, evaluation/, *_xyz.json, *_K.json)")
    source.add_argument("--rhd", type=Path, help="an RHD root (training/, evaluation/)")
    parser.add_argument("--backgrounds", type=Path, help="with --data-dir: the background folder (its test images)")
    parser.add_argument("--split", choices=("training", "evaluation"), default="evaluation", help="FreiHAND/RHD split")
    parser.add_argument("--samples", type=int, help="evaluate a seeded choice of this many samples (default: all)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--provider", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument(
        "--crop-views", type=int, choices=CROP_VIEW_COUNTS, default=1, help="views of each crop, as a capture's"
    )
    parser.add_argument("--out", type=Path, help="write metrics.json, pck_3d.png and metrics.md here")
    args = parser.parse_args(argv)
    if args.data_dir is not None and args.backgrounds is None:
        parser.error("--data-dir needs --backgrounds")
    if args.samples is not None and args.samples < 1:
        parser.error("--samples must be at least 1")
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        parser.error(f"--out {args.out}: is a file; it names the report's folder")
    return args


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
    try:
        # The rendered set and the backgrounds report missing or unreadable files as OSError / ValueError.
        runner = DetNetRunner(args.onnx, provider=args.provider)
        dataset, description = open_dataset(args, runner.framing)
        report = evaluate(runner, dataset, description, args.samples, args.seed, args.crop_views)
    except (HandMocapError, OSError, ValueError) as error:
        raise SystemExit(f"error: {error}") from None
    if args.out is not None:
        write_report(report, args.out)
        log.info("wrote %s", args.out)
    settings = report["settings"]
    views = len(settings["crop_views"])
    print(f"{settings['data']['dataset']}: {settings['samples']} samples (seed {settings['seed']}), {views} crop views")
    print(headline_table(report["metrics"]))
    if "confidence" in report["metrics"]:
        print(confidence_line(report["metrics"]["confidence"]))


if __name__ == "__main__":
    main()
