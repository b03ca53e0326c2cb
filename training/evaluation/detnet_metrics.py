"""DetNet's evaluation metrics: 2D PCK and error, the 3D PCK curve, AUC and EPE, per joint, and confidence.

Pure numpy over stacked labels and predictions (``evaluate_detnet`` runs the model and writes the report):

- 2D, over the joints inside the crop (``visible``): PCK at 0.05, 0.1 and 0.2 of the box side (1.3 × the joint
  box, whatever the crop's margin: for the 128 px crops 6.4, 12.8 and 25.6 crop px) and the mean error in crop px
  (and in box sides, comparable across crop sizes);
- 3D, over all 21 joints of the samples with 3D labels: predicted and true xyz in DetNet's normalised frame, made
  relative to the root, the middle MCP (DESIGN.md's root and the origin of DetNet's frame; the prediction is
  re-centred on its own middle MCP, whose error is then zero and, as in the standard protocol, counted), and
  scaled to millimetres by the *true* wrist → middle-MCP length (``bone_m`` × 1000): wrong proportions count, the
  absolute scale a monocular crop cannot know does not. PCK is the fraction of joints with error ≤ t, for
  t = 0 … 50 mm; the AUC is that of the Zimmermann & Brox protocol (``hand3d``'s ``EvalUtil.get_measures``): the
  trapezoid area under PCK over evenly spaced thresholds from 20 to 50 mm (1 mm apart) divided by the 30 mm
  range, in [0, 1]; and the mean 3D error (EPE) in mm;
- per joint (``skeleton.JOINT_NAMES``) the mean 2D and 3D errors; and every metric again over the joints the
  data marks ``occluded`` (self-occluded in the image) and over the rest, when any joint is so marked
  (FreiHAND has no such labels);
- how well DetNet's confidence (the mean over joints of a crop, which the tracker's search compares and
  thresholds) tells hands from no hand: its percentiles on the hand crops and on crops without a hand, and the
  probability that a random hand crop is the more confident of a pair.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from addon.core.crop_framing import CropFraming
from addon.core.skeleton import JOINT_NAMES, ROOT_JOINT

from ..data.render_dataset import BOX_MARGIN

PCK_2D_FRACTIONS = (0.05, 0.1, 0.2)
"""2D PCK thresholds as fractions of the box side (1.3 × the joint box: the crop side of the 128 px variants)."""
PCK_3D_THRESHOLDS_MM = np.linspace(0.0, 50.0, 51)
"""Thresholds of the reported 3D PCK curve, mm."""
AUC_THRESHOLDS_MM = np.linspace(20.0, 50.0, 31)
"""Thresholds the AUC integrates PCK over, mm."""
CONFIDENCE_PERCENTILES = (5, 50, 95)
"""Percentiles of the per-crop confidence that are reported."""


def pck(errors: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """``(M,)`` errors and ``(T,)`` thresholds (same unit) → ``(T,)`` fraction of errors ≤ each threshold."""
    errors = np.asarray(errors, dtype=np.float64).reshape(-1)
    return (errors[:, None] <= np.asarray(thresholds)[None, :]).mean(axis=0)


def auc(errors_mm: np.ndarray, thresholds_mm: np.ndarray = AUC_THRESHOLDS_MM) -> float:
    """Area under the PCK curve over evenly spaced ``thresholds_mm`` (trapezoids), divided by their range: [0, 1]."""
    curve = pck(errors_mm, thresholds_mm)
    area = np.sum(0.5 * (curve[1:] + curve[:-1]) * np.diff(thresholds_mm))  # np.trapz, which NumPy 2 deprecates
    return float(area / (thresholds_mm[-1] - thresholds_mm[0]))


def errors_2d(uv_predicted: np.ndarray, uv_true: np.ndarray) -> np.ndarray:
    """``(N, 21, 2)`` predicted and true crop pixels → ``(N, 21)`` distances, crop px."""
    return np.linalg.norm(np.asarray(uv_predicted, np.float64) - uv_true, axis=-1)


def errors_3d_mm(xyz_predicted: np.ndarray, xyz_true: np.ndarray, bone_m: np.ndarray) -> np.ndarray:
    """``(N, 21)`` distances in mm between ``(N, 21, 3)`` DetNet-frame joints, each made relative to its own root.

    Both are in units of the reference bone; ``(N,)`` ``bone_m``, the true reference length in metres, scales them.
    """
    predicted = np.asarray(xyz_predicted, np.float64)
    true = np.asarray(xyz_true, np.float64)
    predicted = predicted - predicted[:, ROOT_JOINT : ROOT_JOINT + 1]
    true = true - true[:, ROOT_JOINT : ROOT_JOINT + 1]
    return np.linalg.norm(predicted - true, axis=-1) * (1000.0 * np.asarray(bone_m, np.float64))[:, None]


def box_side_px(framing: CropFraming) -> float:
    """The PCK box's side (``BOX_MARGIN`` × the joint box) in crop pixels of ``framing``'s crops."""
    return framing.size * BOX_MARGIN / framing.box_scale


def summary_2d(errors_px: np.ndarray, mask: np.ndarray, box_px: float) -> dict[str, Any] | None:
    """2D figures of the ``(N, 21)`` errors (crop px) where ``mask``, PCK of a box ``box_px`` crop pixels across;
    None when it selects nothing."""
    selected = errors_px[mask]
    if selected.size == 0:
        return None
    thresholds = np.array(PCK_2D_FRACTIONS) * box_px
    return {
        "joints": int(selected.size),
        "mean_error_px": float(selected.mean()),
        "mean_error_box": float(selected.mean() / box_px),
        "pck": {
            f"{fraction:g}": float(value)
            for fraction, value in zip(PCK_2D_FRACTIONS, pck(selected, thresholds), strict=True)
        },
    }


def summary_3d(errors_mm: np.ndarray, mask: np.ndarray) -> dict[str, Any] | None:
    """3D figures of the ``(N, 21)`` errors where ``mask``; None when it selects nothing."""
    selected = errors_mm[mask]
    if selected.size == 0:
        return None
    return {
        "joints": int(selected.size),
        "mean_error_mm": float(selected.mean()),
        "auc_20_50": auc(selected),
        "pck_curve": [float(value) for value in pck(selected, PCK_3D_THRESHOLDS_MM)],
    }


def per_joint(errors: np.ndarray, mask: np.ndarray) -> dict[str, float | None]:
    """Mean of the ``(N, 21)`` errors of each joint where ``mask``, by joint name (None where none is selected)."""
    counts = mask.sum(axis=0)
    sums = np.where(mask, errors, 0.0).sum(axis=0)
    return {name: float(s / n) if n else None for name, s, n in zip(JOINT_NAMES, sums, counts, strict=True)}


def compute_metrics(labels: dict[str, np.ndarray], box_px: float = 128.0) -> dict[str, Any]:
    """All figures (see the module docstring) of stacked labels and predictions.

    Args:
        labels: the sample keys of ``LABEL_KEYS`` stacked over ``N`` samples, plus ``uv_predicted`` (N, 21, 2) crop
            pixels and ``xyz_predicted`` (N, 21, 3) DetNet frame.
        box_px: the PCK box's side in crop pixels (``box_side_px``).
    """
    error_px = errors_2d(labels["uv_predicted"], labels["uv"])
    error_mm = errors_3d_mm(labels["xyz_predicted"], labels["xyz"], labels["bone_m"])
    in_crop = labels["visible"].astype(bool)
    with_3d = np.broadcast_to(labels["has_3d"].astype(bool)[:, None], in_crop.shape)
    occluded = labels["occluded"].astype(bool)
    groups = {"all": np.ones_like(occluded)}
    if occluded.any():
        groups |= {"unoccluded": ~occluded, "occluded": occluded}
    return {
        "2d": {name: summary_2d(error_px, in_crop & group, box_px) for name, group in groups.items()},
        "3d": {name: summary_3d(error_mm, with_3d & group) for name, group in groups.items()},
        "per_joint_2d_px": per_joint(error_px, in_crop),
        "per_joint_3d_mm": per_joint(error_mm, with_3d),
    }


def confidence_metrics(hand: np.ndarray, background: np.ndarray) -> dict[str, Any]:
    """How the per-crop mean confidence separates ``(N, 21)`` hand crops from ``(M, 21)`` crops without a hand:
    ``CONFIDENCE_PERCENTILES`` of each and ``separation``, P(hand crop > background crop) over all pairs (ties
    count half; 1 is perfect, 0.5 is chance)."""
    hand_scores, background_scores = hand.mean(axis=1), np.sort(background.mean(axis=1))
    below = np.searchsorted(background_scores, hand_scores, side="left")  # background crops less confident
    not_above = np.searchsorted(background_scores, hand_scores, side="right")
    pairs = len(hand_scores) * len(background_scores)
    separation = (below.sum() + 0.5 * (not_above - below).sum()) / pairs

    def percentiles(scores: np.ndarray) -> dict[str, float]:
        return {
            f"p{q}": float(value)
            for q, value in zip(CONFIDENCE_PERCENTILES, np.percentile(scores, CONFIDENCE_PERCENTILES), strict=True)
        }

    return {
        "hand": {"crops": len(hand_scores), "mean": float(hand_scores.mean()), **percentiles(hand_scores)},
        "background": {
            "crops": len(background_scores),
            "mean": float(background_scores.mean()),
            **percentiles(background_scores),
        },
        "separation": float(separation),
    }
