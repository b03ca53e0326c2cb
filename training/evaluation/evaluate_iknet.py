"""Evaluate IKNet on held-out sampled poses, against the analytic swing-only baseline.

    python -m training.evaluation.evaluate_iknet --onnx assets/models/iknet.onnx [--samples 10000] [--json out.json] \\
        [--posdata posdata.npz ...]

Held-out poses come from the pose sampler under its own seed (training draws from ``(seed, step)``
pairs, evaluation from ``EVALUATION_SEED``), each with a random β and global rotation. Two inputs:
clean joints, and joints with 5 mm Gaussian noise per coordinate. With ``--posdata FILE`` (repeatable;
``training.evaluation.posdata``, e.g. DetNet's predictions on the held-out test renders) a third, ``detnet``: DetNet's
xyz fed to IKNet as the product feeds it (``PosData.samples``), the swing baseline reading the same xyz at the rest
joints of the label's β, both against the label's rotations. Metrics per method:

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
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from addon.core import analytic_ik, kinematics, rotations
from addon.core.errors import HandMocapError
from addon.core.hand_model import HandModel, default_hand_model
from addon.core.model_contract import IKNET_CONTRACT
from addon.core.skeleton import ARTICULATED_TAIL, JOINT_NAMES
from addon.inference.runners import open_session

from ..render.pose_sampler import PoseSampler
from .posdata import PosData, load_posdata

log = logging.getLogger(__name__)

EVALUATION_SEED = 20_200_614
NOISE_MM = 5.0
FINGER_BONES = ARTICULATED_TAIL[1:]
POSDATA_INPUT = "detnet"
"""The name of the ``--posdata`` input in the table and the JSON."""


@dataclass(frozen=True)
class IKInput:
    """One evaluation input: what the methods read and the true rotations, ``N`` samples.

    Attributes:
        joints: ``(N, 21, 3)`` float64 observed joints, any origin and scale (the swing baseline's input).
        rest_joints: ``(N, 21, 3)`` float64 rest joints at each sample's β, metres, hand-model rest frame.
        features: ``(N, 84, 3)`` float32 IKNet input built from ``joints`` and ``rest_joints``.
        quat_global: ``(N, 21, 4)`` float64 true global rotations (w, x, y, z).
    """

    joints: np.ndarray
    rest_joints: np.ndarray
    features: np.ndarray
    quat_global: np.ndarray


Solver = Callable[[IKInput], np.ndarray]
"""An ``IKInput`` → ``(N, 21, 4)`` float64 predicted global rotations."""


def onnx_solver(path: Path, batch_size: int = 2048) -> Solver:
    """IKNet's ONNX model at ``path`` on an input's ``features``, ``batch_size`` rows per run (its raw output).

    Raises:
        ModelFileError: ``path`` is missing, unreadable, or not an IKNet (its contract), naming it.
    """
    session = open_session(path, IKNET_CONTRACT, ("features",), ("quat_global",), "cpu", 0)

    def solve(data: IKInput) -> np.ndarray:
        chunks = [
            session.run(None, {"features": data.features[i : i + batch_size]})[0]
            for i in range(0, len(data.features), batch_size)
        ]
        return np.concatenate(chunks).astype(np.float64)

    return solve


def swing_solver(data: IKInput) -> np.ndarray:
    """The analytic swing-only baseline (``analytic_ik.swing_ik``) on an input's joints and rest joints."""
    return analytic_ik.swing_ik(data.joints, data.rest_joints)


def joints_input(joints: np.ndarray, rest_joints: np.ndarray, quat_global: np.ndarray) -> IKInput:
    """The ``IKInput`` of ``(N, 21, 3)`` observed joints at ``(N, 21, 3)`` rest joints, truth ``(N, 21, 4)``."""
    features = kinematics.iknet_input(joints, rest_joints).astype(np.float32)
    return IKInput(joints, rest_joints, features, quat_global)


def sampled_inputs(samples: int, hand_model: HandModel) -> dict[str, IKInput]:
    """``clean`` and ``noisy_5mm``: ``samples`` held-out sampled poses (``EVALUATION_SEED``), exact and noisy."""
    generator = np.random.default_rng(EVALUATION_SEED)
    poses = PoseSampler(hand_model).sample(generator, samples)
    noisy = poses.joints + generator.normal(scale=NOISE_MM * 1e-3, size=poses.joints.shape)
    return {
        "clean": joints_input(poses.joints, poses.rest_joints, poses.quat_global),
        f"noisy_{NOISE_MM:g}mm": joints_input(noisy, poses.rest_joints, poses.quat_global),
    }


def posdata_input(data: PosData, hand_model: HandModel) -> IKInput:
    """All of ``data``: IKNet's features as the product builds them from DetNet's xyz (``PosData.samples``), the
    xyz and the rest joints at the label's β for the baseline, and the label's rotations."""
    samples = data.samples(np.arange(len(data)), hand_model)
    return IKInput(
        joints=data.xyz_pred.astype(np.float64),
        rest_joints=hand_model.rest_joints(data.beta.astype(np.float64)),
        features=samples.features,
        quat_global=samples.quat_global.astype(np.float64),
    )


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


def evaluate(
    solvers: dict[str, Solver], inputs: dict[str, IKInput], hand_model: HandModel
) -> dict[str, dict[str, dict[str, object]]]:
    """``{input: {method: metrics}}``, FK on ``hand_model``'s default hand."""
    default_rest = hand_model.joint_template
    return {
        input_name: {name: ik_metrics(solve(data), data.quat_global, default_rest) for name, solve in solvers.items()}
        for input_name, data in inputs.items()
    }


def format_table(results: dict[str, dict[str, dict[str, object]]]) -> str:
    lines = [f"{'input':<12} {'method':<16} {'rotation °':>10} {'FK mm':>8} {'twist °':>8}"]
    for input_name, methods in results.items():
        for method, metrics in methods.items():
            lines.append(
                f"{input_name:<12} {method:<16} {metrics['rotation_deg']:>10.2f} {metrics['fk_mm']:>8.2f} "
                f"{metrics['twist_deg']:>8.2f}"
            )
    return "\n".join(lines)


def describe_posdata(data: PosData) -> str:
    """One line per file of ``data``: its samples and the DetNet and renders they came from."""
    return "\n".join(
        f"{POSDATA_INPUT}: {entry['samples']} DetNet predictions from {entry['path']} (DetNet sha256 "
        f"{str(entry['detnet_sha256'])[:12]}, renders {entry['data_dirs']}, augment {entry['augment']})"
        for entry in data.files
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--onnx", type=Path, required=True, help="an exported iknet.onnx")
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--json", type=Path, help="also write the full results here")
    parser.add_argument(
        "--posdata",
        type=Path,
        action="append",
        help=f"a training.evaluation.posdata file: the {POSDATA_INPUT} input (repeatable)",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
    if args.samples < 1:
        parser.error(f"--samples must be at least 1 (got {args.samples})")
    if args.json is not None and (not args.json.parent.is_dir() or args.json.is_dir()):
        parser.error(f"{args.json}: needs an existing folder and must not be one")
    hand_model = default_hand_model()
    try:
        posdata = None if args.posdata is None else load_posdata(args.posdata, hand_model)
        iknet = onnx_solver(args.onnx)
    except (OSError, ValueError, HandMocapError) as error:
        parser.error(str(error))
    inputs = sampled_inputs(args.samples, hand_model)
    if posdata is not None:
        inputs[POSDATA_INPUT] = posdata_input(posdata, hand_model)
    results = evaluate({"iknet": iknet, "swing_baseline": swing_solver}, inputs, hand_model)
    print(f"{args.samples} held-out sampled poses (seed {EVALUATION_SEED})")
    if posdata is not None:
        print(describe_posdata(posdata))
    print(format_table(results))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
