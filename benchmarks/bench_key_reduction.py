"""Keys kept by key reduction on the bundled sample, and how close the reduced action comes, evaluated in Blender.

    .venv/bin/python benchmarks/bench_key_reduction.py [--capture take.npz] [--crop-views N]

Captures the sample with the README's command (or reads ``--capture``), then, for each pair of tolerances, writes it
onto a new rig with root motion (``apply.apply_capture`` with ``KeySettings(reduce=True, ...)``), evaluates the
Action on every frame (``scene.frame_set``) and prints: the keys written against one per frame on every curve, the
largest turn of a bone and offset of the wrist from the capture over the frames with a hand, the frames bridged,
and the time the reduction and writing took. The last rows reduce the sample's ground-truth motion (no DetNet
jitter), to show what the motion itself needs.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

_USER_RESOURCES = Path(__file__).resolve().parents[1] / ".blender_user"
os.environ.setdefault("BLENDER_USER_RESOURCES", str(_USER_RESOURCES))

import bpy  # noqa: E402  (after the environment variable)

from addon.blender.apply import apply_capture  # noqa: E402
from addon.blender.keyframes import capture_frames, rest_axes  # noqa: E402
from addon.core import bone_space  # noqa: E402
from addon.core.assets import SAMPLE_CLIP, SAMPLE_TRUTH, asset_path  # noqa: E402
from addon.core.capture_result import CaptureResult  # noqa: E402
from addon.core.key_plan import KeySettings, lost_frames  # noqa: E402
from addon.core.key_reduction import rotation_deviation  # noqa: E402
from addon.core.skeleton import blender_bone_names  # noqa: E402
from addon.inference.crop_views import CROP_VIEW_COUNTS, DEFAULT_CROP_VIEWS  # noqa: E402

TOLERANCES = ((0.5, 1.0), (1.0, 2.0), (1.5, 3.0), (2.0, 5.0))
"""(degrees, millimetres) pairs; the first is issue 39's."""


def measure(result: CaptureResult, degrees: float, millimetres: float) -> str:
    """One table row: write ``result`` reduced at the tolerances into a fresh scene and evaluate it on every frame."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    settings = KeySettings(reduce=True, rotation_tolerance=math.radians(degrees), location_tolerance=millimetres / 1e3)
    start = time.perf_counter()
    rig = apply_capture(scene, result, root_motion=True, keys=settings, report=lambda *_: None)
    seconds = time.perf_counter() - start
    names = blender_bone_names(result.hand)
    axes = rest_axes(rig, names)
    sampled = bone_space.pose_quaternions(result.quat_global, axes)
    location = bone_space.pose_locations(result.root_cam, np.array(rig.data.bones[names[0]].head_local), axes[0])
    bones = [rig.pose.bones[name] for name in names]
    worst_angle, worst_offset = 0.0, 0.0
    lost = lost_frames(result.confidence)
    for index, frame in enumerate(capture_frames(result)):
        if lost[index]:
            continue
        scene.frame_set(int(frame))
        quats = np.array([np.array(bone.rotation_quaternion) for bone in bones])
        worst_angle = max(worst_angle, float(rotation_deviation(sampled[index], quats).max()))
        worst_offset = max(worst_offset, float(np.linalg.norm(np.array(bones[0].location) - location[index])))
    curves = [
        fcurve
        for layer in rig.animation_data.action.layers
        for strip in layer.strips
        for bag in strip.channelbags
        for fcurve in bag.fcurves
    ]
    keys = sum(len(fcurve.keyframe_points) for fcurve in curves)
    full = len(curves) * result.num_frames
    return (
        f"| {degrees:g}° / {millimetres:g} mm | {keys} of {full} ({100.0 * keys / full:.1f} %) "
        f"| {math.degrees(worst_angle):.3f}° | {1000.0 * worst_offset:.3f} mm | {int(lost.sum())} | {seconds:.2f} s |"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capture", type=Path, help="a capture .npz of the sample (default: capture it now)")
    parser.add_argument(
        "--crop-views", type=int, default=DEFAULT_CROP_VIEWS, choices=CROP_VIEW_COUNTS, help="views when capturing"
    )
    args = parser.parse_args()
    if args.capture:
        capture = CaptureResult.load(args.capture)
    else:
        from addon.inference.pipeline import CaptureSettings, run_capture

        settings = CaptureSettings(input=asset_path(SAMPLE_CLIP), crop_views=args.crop_views)
        capture = run_capture(settings, report=lambda *_: None)
    truth = CaptureResult.load(asset_path(SAMPLE_TRUTH))
    print(f"{capture.source}: {capture.num_frames} frames, {len(blender_bone_names())} bones + the wrist's location")
    print("| motion | tolerance | keys kept | largest turn | largest offset | frames bridged | reduce + write |")
    print("|---|---|---|---|---|---|---|")
    for label, result in (("capture", capture), ("ground truth", truth)):
        for degrees, millimetres in TOLERANCES:
            print(f"| {label} " + measure(result, degrees, millimetres))
    return 0


if __name__ == "__main__":
    sys.exit(main())
