"""Choose and measure the shape fit's prior on held-out rendered sequences of known β, then check the sample.

    .venv/bin/python -m benchmarks.shape_fit_eval --data /work/data/shape_eval

The sequences are ``benchmarks/render_shape_sequences.py``'s. Each is captured once per crop-view count (1 and 5)
without smoothing (DetNet's own joints and confidences; cached in ``DATA/captures``, named by the DetNet file's
hash), then fitted with each prior of a grid (``ShapeFitSettings.ratio_error`` × ``outlier_scale``). Printed, as
Markdown tables for the model card (assets/models/HISTORY.md, "Hand shape"):

- per prior, over the held-out captures: the mean |β error| (over the 10 components), the mean bone-length error
  (over the 20 bones, mm and % of the true length) and the mean |hand length error| (wrist → middle fingertip at
  rest, %), with the average hand (β = 0) and the shipped settings as rows; the prior with the least bone-length
  error is marked;
- on the bundled sample (truth β = 0), with the shipped settings: the fitted β's largest and mean |β| and the hand
  length error, for 1 and 5 crop views.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from addon.core.assets import SAMPLE_CLIP, SAMPLE_TRUTH, asset_path
from addon.core.capture_result import CaptureResult
from addon.core.hand_model import HandModel, default_hand_model
from addon.core.kinematics import bone_vectors
from addon.core.shape_fit import ShapeFitSettings, fit_shape_to_sequence
from addon.core.skeleton import BONES
from addon.inference.pipeline import CaptureModels, CaptureSettings, run_capture

log = logging.getLogger("shape_fit_eval")

VIEWS = (1, 5)
RATIO_ERRORS = (0.02, 0.05, 0.08, 0.12, 0.2, 0.3, 0.5)
OUTLIER_SCALES = (math.inf, 2.0, 1.0)
MIDDLE_TIP = 12


@dataclass(frozen=True)
class Capture:
    """DetNet's joints of one sequence at one view count, with the sequence's true β."""

    name: str
    views: int
    joints: np.ndarray
    confidence: np.ndarray
    beta: np.ndarray


@dataclass(frozen=True)
class Score:
    """Errors of one fitted β against the truth."""

    beta: float
    bone_mm: float
    bone_percent: float
    hand_length_percent: float


def hand_length(model: HandModel, beta: np.ndarray) -> float:
    """Wrist → middle fingertip at rest, metres."""
    joints = model.rest_joints(beta)
    return float(np.linalg.norm(joints[MIDDLE_TIP] - joints[0]))


def score(model: HandModel, fitted: np.ndarray, truth: np.ndarray) -> Score:
    true_lengths = np.linalg.norm(bone_vectors(model.rest_joints(truth))[list(BONES)], axis=-1)
    lengths = np.linalg.norm(bone_vectors(model.rest_joints(fitted))[list(BONES)], axis=-1)
    return Score(
        beta=float(np.mean(np.abs(fitted - truth))),
        bone_mm=1000.0 * float(np.mean(np.abs(lengths - true_lengths))),
        bone_percent=100.0 * float(np.mean(np.abs(lengths / true_lengths - 1.0))),
        hand_length_percent=100.0 * abs(hand_length(model, fitted) / hand_length(model, truth) - 1.0),
    )


def capture(video: Path, truth: CaptureResult, views: int, cache: Path, models: CaptureModels) -> Capture:
    """The unsmoothed capture of ``video`` at ``views`` crop views, from the cache when it holds it."""
    path = cache / f"{video.stem}_views{views}.npz"
    if not path.exists():
        settings = CaptureSettings(input=video, crop_views=views, smooth=0.0)
        run_capture(settings, report=lambda level, message: log.debug("%s: %s", level, message), models=models).save(
            path
        )
    result = CaptureResult.load(path)
    return Capture(video.stem, views, result.joints_xyz, result.confidence, truth.beta)


def fit(model: HandModel, item: Capture, settings: ShapeFitSettings) -> np.ndarray:
    # The pipeline fits the frames it could read; unreadable ones have zero confidence and are left out here too.
    readable = item.confidence.max(axis=-1) > 0.0
    return fit_shape_to_sequence(model, item.joints[readable], item.confidence[readable], settings)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="render_shape_sequences' folder")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
    settings = CaptureSettings(input=Path())
    detnet_file = settings.detnet_file()
    detnet = hashlib.sha256(detnet_file.read_bytes()).hexdigest()[:12]
    cache = args.data / "captures" / detnet
    cache.mkdir(parents=True, exist_ok=True)
    model = default_hand_model()
    models = CaptureModels.load(settings)
    videos = sorted(args.data.glob("seq_*.mp4"))
    held_out = [
        capture(video, CaptureResult.load(video.with_suffix(".npz")), views, cache, models)
        for video in videos
        for views in VIEWS
    ]
    truth = CaptureResult.load(asset_path(SAMPLE_TRUTH))
    sample = [capture(asset_path(SAMPLE_CLIP), truth, views, cache, models) for views in VIEWS]

    shipped = ShapeFitSettings()
    grid = itertools.product(RATIO_ERRORS, OUTLIER_SCALES)
    priors = [ShapeFitSettings(ratio_error=error, outlier_scale=scale) for error, scale in grid]
    rows = {"average hand (β = 0)": [score(model, np.zeros(model.num_betas), item.beta) for item in held_out]}
    for settings in priors:
        rows[_label(settings)] = [score(model, fit(model, item, settings), item.beta) for item in held_out]
    best = min((_label(settings) for settings in priors), key=lambda label: np.mean([s.bone_mm for s in rows[label]]))

    print(f"Held out: {len(videos)} rendered sequences × {len(VIEWS)} view counts ({', '.join(map(str, VIEWS))})")
    print(f"DetNet {detnet_file.name} sha256 {detnet}…\n")
    print("| prior | mean abs β error | bone length error (mm) | bone length error (%) | hand length error (%) |")
    print("|---|---|---|---|---|")
    for label, scores in rows.items():
        marks = (" (least bone error)" if label == best else "") + (" (shipped)" if label == _label(shipped) else "")
        fields = ("beta", "bone_mm", "bone_percent", "hand_length_percent")
        beta, bone_mm, bone_percent, length = (np.mean([getattr(s, name) for s in scores]) for name in fields)
        print(f"| {label}{marks} | {beta:.2f} | {bone_mm:.2f} | {bone_percent:.1f} | {length:.1f} |")
    print("\nSample (truth β = 0), shipped settings:\n")
    print("| crop views | largest abs β | mean abs β | hand length error (%) | β |")
    print("|---|---|---|---|---|")
    for item in sample:
        beta = fit(model, item, shipped)
        length = 100.0 * (hand_length(model, beta) / hand_length(model, item.beta) - 1.0)
        print(
            f"| {item.views} | {np.abs(beta).max():.2f} | {np.abs(beta).mean():.2f} | {length:+.1f} "
            f"| {np.array2string(beta, precision=2, suppress_small=True)} |"
        )


def _label(settings: ShapeFitSettings) -> str:
    scale = "least squares" if math.isinf(settings.outlier_scale) else f"Cauchy c = {settings.outlier_scale:g}"
    return f"σ = {settings.ratio_error:g}, {scale}"


if __name__ == "__main__":
    main()
