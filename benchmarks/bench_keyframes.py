"""Time writing a capture's keys: 10,000 frames × all 16 bones (target: under 1 s), bulk versus per key.

    .venv/bin/python benchmarks/bench_keyframes.py [--frames 10000] [--per-key-frames 200] [--repeats 3]

The bulk writer is ``addon.blender.keyframes.write_capture_action`` (a new Action, 64 quaternion F-curves through
``keyframe_points.add`` + ``foreach_set``), timed whole, global → pose conversion included. The per-key
baseline sets each pose bone's quaternion and calls ``keyframe_insert`` on it (4 keys a call) for a shorter
clip, and is extrapolated linearly to the same frame count; ``keyframe_insert`` gets slower as curves grow, so
the extrapolation flatters it.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("BLENDER_USER_RESOURCES", str(Path(__file__).resolve().parents[1] / ".blender_user"))

import bpy  # after the user folder is redirected
import numpy as np

from addon.blender.keyframes import write_capture_action
from addon.blender.rig import build_hand_rig
from addon.core import bone_space, rotations
from addon.core.capture_result import CaptureResult
from addon.core.hand_model import default_hand_model
from addon.core.skeleton import blender_bone_names


def random_capture(frames: int) -> CaptureResult:
    rng = np.random.default_rng(0)
    quat = rotations.canonical(rotations.normalize(rng.normal(size=(frames, 21, 4))))
    return CaptureResult(
        joints_uv=np.zeros((frames, 21, 2)),
        joints_xyz=np.zeros((frames, 21, 3)),
        quat_global=quat,
        beta=np.zeros(10),
        confidence=np.ones((frames, 21)),
        frame_index=np.arange(frames),
        fps=30.0,
        image_size=(640, 480),
        hand="right",
        source="bench.npz",
    )


def new_rig() -> bpy.types.Object:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return build_hand_rig(bpy.context.scene.collection, default_hand_model(), np.zeros(10))


def time_bulk(frames: int, repeats: int) -> list[float]:
    result = random_capture(frames)
    times = []
    for _ in range(repeats):
        rig = new_rig()
        start = time.perf_counter()
        write_capture_action(rig, result, "bench")
        times.append(time.perf_counter() - start)
    return times


def time_per_key(frames: int) -> float:
    result = random_capture(frames)
    rig = new_rig()
    names = blender_bone_names("right")
    axes = np.array([np.array(rig.data.bones[name].matrix_local.to_3x3()) for name in names])
    quats = bone_space.pose_quaternions(result.quat_global, axes)
    bones = [rig.pose.bones[name] for name in names]
    start = time.perf_counter()
    for t in range(frames):
        for bone, quat in zip(bones, quats[t], strict=True):
            bone.rotation_quaternion = quat
            bone.keyframe_insert("rotation_quaternion", frame=t + 1)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--per-key-frames", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    bulk = time_bulk(args.frames, args.repeats)
    per_key = time_per_key(args.per_key_frames)
    keys = args.frames * 16 * 4
    extrapolated = per_key * args.frames / args.per_key_frames
    print(f"bpy {bpy.app.version_string}; {args.frames} frames × 16 bones × 4 quaternion channels = {keys:,} keys")
    print(
        f"  bulk (write_capture_action):      median {np.median(bulk):.3f} s, best {min(bulk):.3f} s "
        f"over {args.repeats} runs (target < 1 s)"
    )
    print(
        f"  per key (keyframe_insert):        {per_key:.3f} s for {args.per_key_frames} frames, "
        f"extrapolated ×{args.frames / args.per_key_frames:g} → {extrapolated:.1f} s "
        f"({extrapolated / np.median(bulk):.0f}× the bulk time)"
    )


if __name__ == "__main__":
    main()
