"""How close a default capture's bone rotations come to the truth, and how many keys they need, on held-out rendered
sequences and on the bundled sample.

    .venv/bin/python -m benchmarks.rotation_eval --data /work/data/shape_eval

The sequences are ``benchmarks/render_shape_sequences.py``'s (``seq_NN.mp4`` beside its truth ``seq_NN.npz``; fast
motion: five gestures a second). Each clip is captured with the default settings; its rotations and the truth's are
turned into the pose quaternions a rig keys (``bone_space.pose_quaternions``: each bone relative to its parent, in
its rest axes, at the fitted β for both), and printed per set as a Markdown row: the mean angle between them over
bones and frames (the hand bone, the fingers' first bones, and their middle and last ones apart), and the share of
keys ``key_plan.plan_keys`` keeps at issue 39's 0.5° / 1 mm.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from addon.core import bone_space
from addon.core.assets import SAMPLE_CLIP, SAMPLE_TRUTH, asset_path
from addon.core.capture_result import CaptureResult
from addon.core.hand_model import default_hand_model
from addon.core.key_plan import KeySettings, plan_keys
from addon.core.key_reduction import rotation_deviation
from addon.inference.pipeline import CaptureModels, CaptureSettings, run_capture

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


def measure(clips: list[tuple[Path, Path]], models: CaptureModels) -> tuple[np.ndarray, float]:
    """``(frames, 16)`` degrees between captured and true pose rotations over ``clips`` (video, truth), and the
    share of keys kept."""
    errors, kept, samples = [], 0, 0
    for video, truth_path in clips:
        result = run_capture(CaptureSettings(input=video), models=models, report=lambda level, message: None)
        truth = CaptureResult.load(truth_path)
        captured, location = pose_rotations(result, result.beta)
        true, _ = pose_rotations(truth, result.beta)
        angles = [rotation_deviation(true[:, bone], captured[:, bone]) for bone in range(captured.shape[1])]
        errors.append(np.degrees(np.stack(angles, axis=1)))
        frames = np.arange(result.num_frames, dtype=np.float64)
        plan = plan_keys(frames, captured, location, result.confidence, KeySettings(reduce=True))
        kept, samples = kept + plan.keys, samples + plan.samples
    return np.concatenate(errors), kept / samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="render_shape_sequences.py's folder")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    sequences = [(video, video.with_suffix(".npz")) for video in sorted(args.data.glob("seq_*.mp4"))]
    models = CaptureModels.load(CaptureSettings(input=asset_path(SAMPLE_CLIP)))
    print("| clips | bone rotation error, mean | hand | first bones | middle, last | keys kept at 0.5° / 1 mm |")
    print("|---|---|---|---|---|---|")
    sets = (
        (f"{len(sequences)} held-out sequences", sequences),
        ("the sample", [(asset_path(SAMPLE_CLIP), asset_path(SAMPLE_TRUTH))]),
    )
    for label, clips in sets:
        errors, share = measure(clips, models)
        groups = " | ".join(f"{errors[:, bones].mean():.2f}°" for bones in BONE_GROUPS.values())
        print(f"| {label} | {errors.mean():.2f}° | {groups} | {100.0 * share:.1f} % |")


if __name__ == "__main__":
    main()
