"""Time the shape fit of a 1,000-frame sequence (target: under 5 ms).

    .venv/bin/python benchmarks/bench_shape_fit.py [--frames 1000] [--repeats 50]

Prints the median and best wall time of ``fit_shape_to_sequence`` (weighted median bone ratios over confident
frames + robust MAP Levenberg–Marquardt) on DetNet-like normalised joints of a random hand shape.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from addon.core.hand_model import default_hand_model
from addon.core.kinematics import forward_kinematics, normalize_joints
from addon.core.rotations import normalize
from addon.core.shape_fit import fit_shape_to_sequence


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    model = default_hand_model()
    beta = rng.normal(size=model.num_betas)
    poses = normalize(
        np.tile([1.0, 0.0, 0.0, 0.0], (args.frames, 21, 1)) + rng.normal(scale=0.2, size=(args.frames, 21, 4))
    )
    joints = normalize_joints(forward_kinematics(poses, model.rest_joints(beta)))
    joints += rng.normal(scale=0.02, size=joints.shape)
    confidence = rng.uniform(0.2, 1.0, size=(args.frames, 21))

    fit_shape_to_sequence(model, joints, confidence)
    times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        fit_shape_to_sequence(model, joints, confidence)
        times.append(time.perf_counter() - start)
    times_ms = 1000.0 * np.array(times)
    print(
        f"shape fit, {args.frames} frames: median {np.median(times_ms):.2f} ms, best {times_ms.min():.2f} ms "
        f"over {args.repeats} runs (target < 5 ms)"
    )


if __name__ == "__main__":
    main()
