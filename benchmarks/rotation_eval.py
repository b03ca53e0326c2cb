"""How close a default capture comes to the truth (joints in the image, the wrist, the bone rotations), and how many
keys its rotations need, on held-out rendered sequences and on the bundled sample.

    .venv/bin/python -m benchmarks.rotation_eval --data /work/data/shape_eval [--smooth 0]

The sequences are ``benchmarks/render_shape_sequences.py``'s (``seq_NN.mp4`` beside its truth ``seq_NN.npz``; fast
motion: five gestures a second). Each clip is captured with the default settings; its rotations and the truth's are
turned into the pose quaternions a rig keys (``bone_space.pose_quaternions``: each bone relative to its parent, in
its rest axes, at the fitted β for both), and printed per set as a Markdown row: over the frames with a hand, the
joints' mean 2D error and PCK@0.1 (``bench_vs_mediapipe.errors``: of 1.3 × the true joint box) and the wrist's mean
distance from the truth (``root_cam``); the mean angle between the rotations over bones and frames (the hand bone,
the fingers' first bones, and their middle and last ones apart), and the share of keys ``key_plan.plan_keys`` keeps
at issue 39's 0.5° / 1 mm.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from addon.core import bone_space
from addon.core.assets import SAMPLE_CLIP, SAMPLE_TRUTH, asset_path
from addon.core.capture_result import CaptureResult
from addon.core.filters import DEFAULT_SMOOTH
from addon.core.hand_model import default_hand_model
from addon.core.key_plan import KeySettings, plan_keys
from addon.core.key_reduction import rotation_deviation
from addon.inference.pipeline import CaptureModels, CaptureSettings, run_capture
from benchmarks import bench_vs_mediapipe

BONE_GROUPS = {
    "hand": np.flatnonzero(bone_space.ARTICULATED_PARENT < 0),
    "first": np.flatnonzero(bone_space.ARTICULATED_PARENT == 0),
    "middle, last": np.flatnonzero(bone_space.ARTICULATED_PARENT > 0),
}
"""Columns of the table: indices into ``ARTICULATED_JOINTS`` of the hand bone, the bones that hang off it (each
finger's first) and the rest."""


def pose_rotations(result: CaptureResult, beta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(T, 16, 4)`` pose quaternions and ``(T, 3)`` pose locations of ``result`` on a rig at ``beta``."""
    rest = default_hand_model().rest_joints(beta) @ bone_space.ARMATURE_FROM_CAMERA.T
    axes = bone_space.bone_rest_axes(rest, result.hand)
    location = bone_space.pose_locations(result.root_cam, rest[0], axes[0])
    return bone_space.pose_quaternions(result.quat_global, axes), location


def measure(
    clips: list[tuple[Path, Path]], models: CaptureModels, smooth: float = DEFAULT_SMOOTH
) -> tuple[np.ndarray, dict[str, float], float]:
    """``(frames, 16)`` degrees between captured and true pose rotations over ``clips`` (video, truth) captured at
    the smoothing strength ``smooth``, the joints' and the wrist's errors (pooled over the frames with a hand) and
    the share of keys kept."""
    angles_by_clip, kept, samples = [], 0, 0
    joint_errors, wrist = [], []
    for video, truth_path in clips:
        settings = CaptureSettings(input=video, smooth=smooth)
        result = run_capture(settings, models=models, report=lambda level, message: None)
        truth = CaptureResult.load(truth_path)
        found = settings.tracker.found_hand(result.confidence)
        joint_errors.append(bench_vs_mediapipe.errors(result.joints_uv, found, truth.joints_uv))
        wrist.append(np.linalg.norm(result.root_cam - truth.root_cam, axis=-1)[found])
        captured, location = pose_rotations(result, result.beta)
        true, _ = pose_rotations(truth, result.beta)
        angles = [rotation_deviation(true[:, bone], captured[:, bone]) for bone in range(captured.shape[1])]
        angles_by_clip.append(np.degrees(np.stack(angles, axis=1)))
        frames = np.arange(result.num_frames, dtype=np.float64)
        plan = plan_keys(frames, captured, location, result.confidence, KeySettings(reduce=True))
        kept, samples = kept + plan.keys, samples + plan.samples
    frames = np.array([clip["frames_with_hand"] for clip in joint_errors])  # each clip's joints, pooled
    errors = {
        "px": float(np.average([clip["mean_px"] for clip in joint_errors], weights=frames)),
        "pck": float(np.average([clip["pck@0.1"] for clip in joint_errors], weights=frames)),
        "wrist_mm": 1000.0 * float(np.concatenate(wrist).mean()),
    }
    return np.concatenate(angles_by_clip), errors, kept / samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="render_shape_sequences.py's folder")
    parser.add_argument("--smooth", type=float, default=DEFAULT_SMOOTH, help="smoothing strength (0: none)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    sequences = [(video, video.with_suffix(".npz")) for video in sorted(args.data.glob("seq_*.mp4"))]
    models = CaptureModels.load(CaptureSettings(input=asset_path(SAMPLE_CLIP)))
    print(
        "| clips | 2D error | PCK@0.1 | wrist | bone rotation error, mean | hand | first bones | middle, last "
        "| keys kept at 0.5° / 1 mm |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    sets = (
        (f"{len(sequences)} held-out sequences", sequences),
        ("the sample", [(asset_path(SAMPLE_CLIP), asset_path(SAMPLE_TRUTH))]),
    )
    for label, clips in sets:
        angles, errors, share = measure(clips, models, args.smooth)
        groups = " | ".join(f"{angles[:, bones].mean():.2f}°" for bones in BONE_GROUPS.values())
        joints = f"{errors['px']:.2f} px | {100.0 * errors['pck']:.1f} % | {errors['wrist_mm']:.1f} mm"
        print(f"| {label} | {joints} | {angles.mean():.2f}° | {groups} | {100.0 * share:.1f} % |")


if __name__ == "__main__":
    main()
