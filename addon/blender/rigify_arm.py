"""A generated Rigify rig's arm: which hand control moves the hand in the arm's present IK/FK state.

Rigify keeps an arm's IK-FK switch as the custom property ``IK_FK`` of ``upper_arm_parent.R`` (``.L``): 0 is IK,
1 is FK. The arm's ``ORG-`` bones copy the FK chain, then the IK chain with influence ``1 − IK_FK``, so ``hand_fk.R``
turns the hand in FK and ``hand_ik.R`` in IK; keys on the other control are hidden until the switch moves. The
fingers' controls (``f_index.01.R`` …) hang below ``DEF-hand.R`` and follow the hand in either state.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass

import bpy

from ..core.skeleton import SIDE_SUFFIX, blender_bone_names
from ..inference.report import Report

log = logging.getLogger(__name__)

SWITCH_BONE = "upper_arm_parent.{side}"
SWITCH = "IK_FK"
CONTROLS = {"IK": "hand_ik.{side}", "FK": "hand_fk.{side}"}
"""The hand control that moves the hand in each state of the switch."""


@dataclass(frozen=True)
class ArmState:
    """An arm's IK-FK switch as the bake finds it.

    Attributes:
        switch: the pose bone holding ``IK_FK``.
        value: its present value, 0 (IK) … 1 (FK).
        state: ``"IK"`` below 0.5, ``"FK"`` from there.
        animated: whether an F-curve or a driver of the rig's animation moves it.
    """

    switch: str
    value: float
    state: str
    animated: bool

    @property
    def control(self) -> str:
        """The hand control keyed in this state (``hand_ik.R`` or ``hand_fk.R``, the side of ``switch``)."""
        return CONTROLS[self.state].format(side=self.switch.rpartition(".")[2])


def arm_state(target: bpy.types.Object, hand: str) -> ArmState | None:
    """The IK-FK switch of ``target``'s ``hand`` arm, or ``None`` when the rig has no Rigify arm on that side."""
    side = SIDE_SUFFIX[hand]
    switch = SWITCH_BONE.format(side=side)
    pose_bone = target.pose.bones.get(switch)
    if pose_bone is None or SWITCH not in pose_bone:
        return None
    if not all(control.format(side=side) in target.data.bones for control in CONTROLS.values()):
        return None
    value = float(pose_bone[SWITCH])
    path = f'pose.bones["{bpy.utils.escape_identifier(switch)}"]["{SWITCH}"]'
    return ArmState(switch, value, "IK" if value < 0.5 else "FK", _animated(target, path))


def _animated(target: bpy.types.Object, path: str) -> bool:
    animation = target.animation_data
    if animation is None:
        return False
    if any(driver.data_path == path for driver in animation.drivers):
        return True
    actions = {animation.action} | {strip.action for track in animation.nla_tracks for strip in track.strips}
    return any(
        fcurve.data_path == path
        for action in actions
        if action is not None
        for layer in action.layers
        for strip in layer.strips
        for bag in strip.channelbags
        for fcurve in bag.fcurves
    )


def hand_control(
    target: bpy.types.Object, pairs: Mapping[str, str], hand: str, keys_hand: bool, report: Report
) -> dict[str, str]:
    """``pairs`` with the hand bone moved to the control that moves the hand now, when the map names one of a
    Rigify arm's hand controls; reported, with a warning when the switch would hide the hand's keys.

    Args:
        target: the target armature.
        pairs: ``{our bone: target bone}`` of ``hand``'s side.
        hand: ``"right"`` or ``"left"``.
        keys_hand: whether the bake keys the hand (a wrist mode other than ``fingers``).
        report: ``report(level, message)``.
    """
    ours = blender_bone_names(hand)[0]
    arm = arm_state(target, hand)
    side = SIDE_SUFFIX[hand]
    if arm is None or pairs.get(ours) not in {control.format(side=side) for control in CONTROLS.values()}:
        return dict(pairs)
    pairs = {**pairs, ours: arm.control}
    where = f"{target.name}: the {hand} arm is in {arm.state} ({arm.switch} {SWITCH} = {arm.value:.2g})"
    if not keys_hand:
        report("INFO", f"{where}; the hand is left to it, the fingers are keyed on their controls")
        return pairs
    report("INFO", f"{where}: the hand is keyed on {arm.control}, the fingers on their controls")
    if 0.0 < arm.value < 1.0:
        shown = 1.0 - arm.value if arm.state == "IK" else arm.value
        report("WARNING", f"{target.name}: {arm.switch} {SWITCH} is {arm.value:.2g}, between IK and FK: "
                          f"the keys on {arm.control} show only {shown:.0%}")  # fmt: skip
    if arm.animated:
        report("WARNING", f"{target.name}: {arm.switch} {SWITCH} is animated: the keys on {arm.control} are hidden "
                          f"wherever it moves to {'FK' if arm.state == 'IK' else 'IK'}")  # fmt: skip
    return pairs
