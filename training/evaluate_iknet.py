"""Evaluate IKNet on held-out sampled poses, against the analytic swing-only baseline.

    python -m training.evaluate_iknet --onnx assets/models/iknet.onnx [--samples 10000] [--json out.json]

Held-out poses come from the pose sampler under its own seed (training draws from ``(seed, step)``
pairs, evaluation from ``EVALUATION_SEED``), each with a random β and global rotation. Two inputs:
clean joints, and joints with 5 mm Gaussian noise per coordinate. Metrics per method:

- ``rotation_deg``: mean angle between predicted and true global rotations over all 21 (wrist + 20 bones);
- ``fk_mm``: mean joint distance after FK of the predicted and of the true rotations on the default
  hand (β = 0, wrist at the origin), in millimetres;
- ``twist_deg``: mean |twist| about each bone of the error rotation, over the 15 finger bones.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnxruntime

from addon.core import analytic_ik, kinematics, rotations
from addon.core.hand_model import default_hand_model
from addon.core.skeleton import ARTICULATED_TAIL, JOINT_NAMES

from .pose_sampler import PoseSampler

log = logging.getLogger(__name__)

EVALUATION_SEED = 20_200_614
NOISE_MM = 5.0
FINGER_BONES = ARTICULATED_TAIL[1:]

Solver = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``(N, 21, 3)`` observed joints, ``(N, 21, 3)`` rest joints → ``(N, 21, 4)`` global rotations."""


def onnx_solver(path: Path, batch_size: int = 2048) -> Solver:
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])

    def solve(joints: np.ndarray, rest_joints: np.ndarray) -> np.ndarray:
        features = kinematics.iknet_input(joints, rest_joints).astype(np.float32)
        chunks = [
            session.run(None, {"features": features[i : i + batch_size]})[0]
            for i in range(0, len(features), batch_size)
        ]
        return np.concatenate(chunks).astype(np.float64)

    return solve


def twist_angles(quat_error: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """``(..., 4)`` rotations and ``(..., 3)`` unit axes → ``(...)`` |twist| in radians (swing–twist split)."""
    projection = np.sum(quat_error[..., 1:] * axes, axis=-1)
    return np.abs(2.0 * np.arctan2(np.abs(projection), np.abs(quat_error[..., 0])))


def ik_metrics(predicted: np.ndarray, truth: np.ndarray, default_rest: np.ndarray) -> dict[str, object]:
    """Metrics of ``(N, 21, 4)`` predicted against true global rotations (see the module docstring)."""
    angles = np.degrees(rotations.angle_between(predicted, truth))
    fk_predicted = kinematics.forward_kinematics(predicted, default_rest)
    fk_truth = kinematics.forward_kinematics(truth, default_rest)
    fk_mm = 1000.0 * np.linalg.norm(fk_predicted - fk_truth, axis=-1)
    # The error expressed in the rest frame: truth⁻¹ · predicted, twisting about the rest bone direction.
    error = rotations.multiply(rotations.conjugate(truth), predicted)
    rest_directions = kinematics.bone_directions(default_rest)
    twist = np.degrees(twist_angles(error[:, FINGER_BONES], rest_directions[FINGER_BONES]))
    return {
        "rotation_deg": float(angles.mean()),
        "fk_mm": float(fk_mm.mean()),
        "twist_deg": float(twist.mean()),
        "per_bone_rotation_deg": {JOINT_NAMES[b]: float(angles[:, b].mean()) for b in range(1, 21)},
        "per_bone_twist_deg": {JOINT_NAMES[b]: float(t) for b, t in zip(FINGER_BONES, twist.mean(axis=0), strict=True)},
    }


def evaluate(solvers: dict[str, Solver], samples: int) -> dict[str, dict[str, dict[str, object]]]:
    """``{input: {method: metrics}}`` for ``input`` in ``clean`` and ``noisy_5mm``."""
    model = default_hand_model()
    generator = np.random.default_rng(EVALUATION_SEED)
    poses = PoseSampler(model).sample(generator, samples)
    inputs = {
        "clean": poses.joints,
        f"noisy_{NOISE_MM:g}mm": poses.joints + generator.normal(scale=NOISE_MM * 1e-3, size=poses.joints.shape),
    }
    results: dict[str, dict[str, dict[str, object]]] = {}
    for input_name, joints in inputs.items():
        results[input_name] = {
            name: ik_metrics(solve(joints, poses.rest_joints), poses.quat_global, model.joint_template)
            for name, solve in solvers.items()
        }
    return results


def format_table(results: dict[str, dict[str, dict[str, object]]]) -> str:
    lines = [f"{'input':<12} {'method':<16} {'rotation °':>10} {'FK mm':>8} {'twist °':>8}"]
    for input_name, methods in results.items():
        for method, metrics in methods.items():
            lines.append(
                f"{input_name:<12} {method:<16} {metrics['rotation_deg']:>10.2f} {metrics['fk_mm']:>8.2f} "
                f"{metrics['twist_deg']:>8.2f}"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--onnx", type=Path, required=True, help="an exported iknet.onnx")
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--json", type=Path, help="also write the full results here")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
    results = evaluate({"iknet": onnx_solver(args.onnx), "swing_baseline": analytic_ik.swing_ik}, args.samples)
    print(f"{args.samples} held-out sampled poses (seed {EVALUATION_SEED})")
    print(format_table(results))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
