"""What an animator sees of the bundled sample retargeted onto character rigs, per rig and wrist mode.

    .venv/bin/python -m benchmarks.retarget_rigs

The rigs and measures are ``blender_tests/test_retarget_rigs.py``'s (``blender_tests/hand_rigs.py``): T-pose along
−X with zero and random rolls, turned 5° about Z, A-pose 30° down, an FBX import (90° about X, scale 0.01, Mixamo
names), a left T-pose taking the mirrored sample, and a generated Rigify rig in IK and in FK (its deform bones
watched). Prints, over the sample's 90 frames, the worst angle of a finger bone's direction in the palm frame
against ours, the palm's worst turn from where the wrist mode puts it (its twist included), the lowest fingertip on
the frames our hand makes a fist (hand lengths on the palm side) and how far the hand bone's pose matrix moved.
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("BLENDER_USER_RESOURCES", str(Path(__file__).resolve().parents[1] / ".blender_user"))

import bpy  # after the user folder is redirected
import numpy as np

from addon.blender.retarget import detect_bone_map
from addon.core.hand_transfer import WRIST_MODES
from blender_tests.test_retarget_rigs import CHARACTERS, bake_and_see, deform_bones


def generated_rigify(state: str) -> bpy.types.Object:
    """Rigify's human metarig generated, the metarig removed, the right arm's switch set to ``state``."""
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    metarig = bpy.context.active_object
    bpy.ops.pose.rigify_generate()
    bpy.data.objects.remove(metarig)
    rig = bpy.data.objects["rig"]
    rig.location, rig.rotation_euler, rig.scale = (0.2, -0.5, 0.1), (0.0, 0.3, -0.6), (0.8, 0.8, 0.8)
    rig.pose.bones["upper_arm_parent.R"]["IK_FK"] = 0.0 if state == "IK" else 1.0
    return rig


def main() -> None:
    print(f"{'rig':24} {'wrist':9} {'fingers °':>9} {'palm °':>7} {'fist':>5} {'hand moved':>10}")
    cases = [(name, build, hand, {}, "") for name, (build, hand) in CHARACTERS.items()]
    for state in ("IK", "FK"):
        cases.append((f"rigify_{state}", lambda state=state: generated_rigify(state), "right", None, "ORG-forearm.R"))
    for name, build, hand, measured, arm in cases:
        for wrist in WRIST_MODES:
            bpy.ops.wm.read_factory_settings(use_empty=True)
            target = build()
            watched = deform_bones(detect_bone_map(target, hand).for_hand(hand)) if measured is None else measured
            seen, _, _, before, after = bake_and_see(target, hand, wrist, watched, arm)
            moved = float(np.max(np.abs(after.hand - before.hand)))
            print(f"{name:24} {wrist:9} {seen.fingers:9.3f} {seen.palm:7.3f} {seen.fist:5.2f} {moved:10.2g}")


if __name__ == "__main__":
    main()
