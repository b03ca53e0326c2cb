"""A capture on one of our hand rigs, baked onto the user's own rig (Rigify, Mixamo, Unreal, VRM or a custom map).

``retarget_capture`` reads both armatures' rest frames, evaluates our rig's action from its F-curves at every
frame of its range (``core.hand_transfer.posed_rotations``, no ``frame_set``), solves the target's pose rotations
with ``core.hand_transfer.transfer_rotations`` and writes them as a **new** Action (one slot for the target object,
linear keys at every frame, written in bulk by ``keyframes.write_fcurve``). The rest poses are matched by full frames
(``hand_frames``): each finger bone takes the direction and flexion axis ours has in the palm frame, whatever the
target's rolls, rest pose or object transform. The wrist mode says what the hand bone does: nothing (``fingers``, the
default), the capture's turn since its first frame on top of the target's own pose (``relative``), or the capture's
camera-space orientation (``camera``). Only keyed bones get curves and have their rotation mode set to quaternions;
the target's existing actions, keys and other bones are never written. The new Action becomes the target's active
one (its previous one kept with a fake user), or goes into a new NLA track with the active action left as it was;
either way the FBX exporter bakes it like any other action.

Bones the bake does not key keep their own motion: those above the keyed ones (the arm, the hand in ``fingers``
mode) are evaluated per frame when the target has NLA tracks or drivers, or under the active action when it stays
active (``push_to_nla``); those below a keyed bone (Unreal's metacarpals) keep their pose rotation. Constraints on
keyed bones override the keys (a generated Rigify rig's ``ORG-``/``DEF-`` bones follow its controls, which the
``rigify`` preset maps). When constraints make the bones the fingers hang from follow the keys (a generated Rigify
rig's fingers hang below ``DEF-hand.R``, which follows the hand control), the solve is repeated with the keys in
place until those bones stop moving. On a Rigify arm the hand is keyed on the control its IK-FK switch shows
(``rigify_arm``: ``hand_ik.R`` in IK, as generated, ``hand_fk.R`` in FK), and the report says so.

Both hands of a take (``retarget_hands``: its ``HandRig.R`` and ``HandRig.L``) bake onto the target's two hands in
one Action: each rig drives the target's hand of its own side, through that side's pairs of the map, planned and
checked as one hand is before anything is created; both sides' curves share the Action's one slot, and a refusal
of either side, or two rigs of one side, leaves the target as it was. ``retarget_capture`` is the one-hand case.

Bone maps are saved as JSON in the extension's user folder (``bone_map_folder``) or at any given path.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ..core import hand_transfer, palm, retarget
from ..core.hand_transfer import WRIST_MODES
from ..core.retarget import BoneMap, RetargetError
from ..core.skeleton import blender_bone_names
from ..inference.report import Report, log_report
from . import hand_frames, rigify_arm
from .keyframes import assign_action, rest_axes, rotation_path, set_keys, write_fcurve
from .pose_reading import source_posed, target_pose
from .writable import refuse_unwritable

log = logging.getLogger(__name__)

ADDON_PACKAGE = __package__.rpartition(".")[0]
BONE_MAP_FOLDER = "bone_maps"
MAX_SOLVES = 6
"""How many times the solve may run when constraints make the target's bones depend on the new keys."""
SETTLED = 1e-5
"""The largest change of an evaluated rotation-matrix entry between two solves that counts as none."""


def bone_map_folder() -> Path:
    """The extension's user folder for bone maps (created); only where the add-on runs as an extension."""
    if not ADDON_PACKAGE.startswith("bl_ext."):
        raise RetargetError("bone maps have no user folder outside the installed extension; give a file path")
    return Path(bpy.utils.extension_path_user(ADDON_PACKAGE, path=BONE_MAP_FOLDER, create=True))


def _map_path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    return path if path.suffix == ".json" or path.is_absolute() else bone_map_folder() / f"{path.name}.json"


def save_bone_map(bone_map: BoneMap, path: str | Path | None = None) -> Path:
    """Write ``bone_map`` as JSON at ``path``, or as ``<name>.json`` in ``bone_map_folder``; returns the file."""
    return retarget.write_bone_map(bone_map, _map_path(path or bone_map.name))


def load_bone_map(name_or_path: str | Path) -> BoneMap:
    """A preset by key (``"mixamo"``), a map saved in ``bone_map_folder`` by name, or a JSON file by path."""
    if str(name_or_path) in retarget.PRESETS:
        return retarget.PRESETS[str(name_or_path)]
    return retarget.read_bone_map(_map_path(name_or_path))


def source_hand(rig: bpy.types.Object) -> str:
    """``"right"`` or ``"left"``: the side whose 16 bones ``rig`` has (one of our hand rigs)."""
    if rig is None or rig.type != "ARMATURE":
        raise RetargetError(f"{getattr(rig, 'name', 'nothing')} is not an armature")
    for hand in retarget.SIDES:
        if all(name in rig.data.bones for name in blender_bone_names(hand)):
            return hand
    raise RetargetError(f"{rig.name} is not a handmocap hand rig (it lacks hand.R, index.01.R … or their .L twins)")


def detect_bone_map(target: bpy.types.Object, hand: str | None = None) -> BoneMap:
    """The preset that fits ``target``'s bone names (``core.retarget.detect_bone_map``)."""
    if target is None or target.type != "ARMATURE":
        raise RetargetError(f"{getattr(target, 'name', 'nothing')} is not an armature")
    return retarget.detect_bone_map([bone.name for bone in target.data.bones], target.name, hand)


def retarget_capture(
    source_rig: bpy.types.Object,
    target_rig: bpy.types.Object,
    bone_map: BoneMap | str | None = None,
    wrist: str = "fingers",
    limits: Mapping[str, float] | None = None,
    action_name: str | None = None,
    *,
    frame_range: tuple[int, int] | None = None,
    push_to_nla: bool = False,
    report: Report = log_report,
) -> bpy.types.Action:
    """Bake the active action of our hand rig ``source_rig`` onto ``target_rig`` as a new Action (module docstring).

    Args:
        source_rig: one of our hand rigs (``rig.build_hand_rig``'s) with a capture as its active action and the
            action's slot for it assigned.
        target_rig: the user's armature.
        bone_map: a ``BoneMap``, a preset key or saved map name (``load_bone_map``), or ``None`` to detect one.
        wrist: ``"fingers"`` (the target's hand bone untouched), ``"relative"`` (the capture's hand turn since the
            first frame, on the target's hand from where its arm holds it) or ``"camera"`` (the capture's hand
            orientation copied in world space); ``core.hand_transfer.WRIST_MODES``.
        limits: ``{our bone name: largest angle of the target bone's pose rotation, radians}``.
        action_name: the new Action's name (default ``<source action>_<target>``).
        frame_range: first and last frame (default: the source action's range); a key on every frame.
        push_to_nla: put the Action in a new NLA track named after it instead of making it the active action.
        report: ``report(level, message)``: which bones get keys, and warnings (a Rigify switch hiding them).

    Returns:
        The new Action. On failure it is removed (even when putting the rest back fails) and the target's animation
        assignment and rotation modes are as before.

    Raises:
        RetargetError: before anything is created, when the source is not one of our rigs, its action or slot is
        missing, the target's NLA is in tweak mode, the wrist mode is unknown, or the map does not fit the target
        (a missing bone, fewer than two knuckles, no hand bone for a wrist mode that keys it).
    """
    return retarget_hands(
        [source_rig],
        target_rig,
        bone_map,
        wrist,
        limits,
        action_name,
        frame_range=frame_range,
        push_to_nla=push_to_nla,
        report=report,
    )


def retarget_hands(
    source_rigs: Sequence[bpy.types.Object],
    target_rig: bpy.types.Object,
    bone_map: BoneMap | str | None = None,
    wrist: str = "fingers",
    limits: Mapping[str, float] | None = None,
    action_name: str | None = None,
    *,
    frame_range: tuple[int, int] | None = None,
    push_to_nla: bool = False,
    report: Report = log_report,
) -> bpy.types.Action:
    """Bake our hand rigs (one or two, one per side: a take's ``HandRig.R`` and ``HandRig.L``) onto the target's
    hands of the same sides, in one new Action: each side as ``retarget_capture`` bakes one, through the same bone
    map (which names both sides' bones; detected per side when ``None``).

    Args:
        source_rigs: our hand rigs, no side twice, each with its capture as its active action.
        limits: ``{our bone name: largest angle, radians}`` for the bones of either side (``hand.L``, …).
        action_name: the new Action's name (default ``<source action>_<target>``, the side's ``.R``/``.L`` left out
            for two hands).
        frame_range: first and last frame (default: from the first to the last frame of the sources' actions).
        target_rig, bone_map, wrist, push_to_nla, report: as for ``retarget_capture`` (one report line per side).

    Returns:
        The new Action, keying both hands. On failure it is removed and the target is as before.

    Raises:
        RetargetError: as ``retarget_capture``, for either side, and for two rigs of one side.
    """
    sides = [source_hand(rig) for rig in source_rigs]
    if not sides:
        raise RetargetError("no hand rig to retarget: make a captured hand rig the active object")
    repeated = sorted({side for side in sides if sides.count(side) > 1})
    if repeated:
        names = ", ".join(rig.name for rig in source_rigs)
        raise RetargetError(f"{names}: more than one {repeated[0]}-hand rig; retarget one hand rig per side")
    if target_rig is None or target_rig.type != "ARMATURE" or target_rig in source_rigs:
        raise RetargetError(
            f"{getattr(target_rig, 'name', 'nothing')} cannot take the capture: choose another armature"
        )
    refuse_unwritable(target_rig, RetargetError)
    if wrist not in WRIST_MODES:
        raise RetargetError(f"wrist mode {wrist!r}: expected one of {', '.join(WRIST_MODES)}")
    if isinstance(bone_map, str):
        bone_map = load_bone_map(bone_map)
    target_names = [bone.name for bone in sorted(target_rig.data.bones, key=lambda bone: len(bone.parent_recursive))]
    bakes = [
        _plan(rig, side, target_rig, target_names, bone_map, wrist, report)
        for rig, side in zip(source_rigs, sides, strict=True)
    ]
    limits = dict(limits or {})
    unknown = [name for name in limits if not any(name in bake.pairs for bake in bakes)]
    if unknown:
        raise RetargetError(f"limits name bones the map does not carry: {', '.join(unknown)}")
    if frame_range is None:
        ranges = [bake.source_action.frame_range for bake in bakes]
        frame_range = (round(min(first for first, _ in ranges)), round(max(last for _, last in ranges)))
    start, end = frame_range
    frames = np.arange(int(start), int(end) + 1, dtype=np.float64)
    if len(frames) == 0:
        raise RetargetError(f"frame range {start}–{end} is empty")
    for bake in bakes:
        bake.prepare(frames, limits)

    animation = target_rig.animation_data
    previous = None if animation is None else (animation.action, animation.action_slot)
    fake_user = None if previous is None or previous[0] is None else previous[0].use_fake_user
    keyed_bones = [name for bake in bakes for name in bake.keyed_bones]
    modes = {name: target_rig.pose.bones[name].rotation_mode for name in keyed_bones}
    action = bpy.data.actions.new(action_name or f"{_take_name(bakes)}_{target_rig.name}")
    track = None
    try:
        slot = action.slots.new(id_type="OBJECT", name=target_rig.name)
        channelbag = action.layers.new("Layer").strips.new(type="KEYFRAME").channelbag(slot, ensure=True)
        if not push_to_nla:
            assign_action(target_rig, action, slot)  # before evaluating: the user's action stops driving the arm
        for bake in bakes:
            bake.write(channelbag, frames, action)
        for name in keyed_bones:
            target_rig.pose.bones[name].rotation_mode = "QUATERNION"
        if push_to_nla:
            track = (target_rig.animation_data or target_rig.animation_data_create()).nla_tracks.new()
            track.name = action.name
            track.strips.new(action.name, int(frames[0]), action).action_slot = slot
        if _has_constraints(target_rig):
            for bake in bakes:
                bake.settle(frames, action)
    except BaseException:
        try:
            _undo(target_rig, previous, fake_user, track, modes)
        finally:
            bpy.data.actions.remove(action)
        raise
    for bake in bakes:
        report("INFO", bake.summary(start, end))
    return action


def _take_name(bakes: list[_HandBake]) -> str:
    """The sources' action name; two hands' without their sides (``hands.R`` and ``hands.L`` → ``hands``)."""
    name = bakes[0].source_action.name
    if len(bakes) > 1:
        for suffix in (".R", ".L", "_R", "_L"):
            name = name.removesuffix(suffix)
    return name


@dataclass
class _HandBake:
    """One side's part of a bake: what is keyed, from which of our rig's bones, and the solve."""

    rig: bpy.types.Object
    hand: str
    target_rig: bpy.types.Object
    target_names: list[str]
    bone_map: BoneMap
    pairs: dict[str, str]
    layout: hand_frames.HandLayout
    keyed: list[str]
    wrist: str
    source_action: bpy.types.Action
    target: hand_transfer.TargetHand | None = None
    read: list[int] | None = None
    solve_inputs: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
    evaluated: tuple[np.ndarray, np.ndarray] | None = None
    hand_basis: np.ndarray | None = None
    fcurves: list[bpy.types.FCurve] | None = None

    @property
    def keyed_bones(self) -> list[str]:
        """The target's bones this side keys, in ``keyed`` order."""
        return [self.pairs[ours] for ours in self.keyed]

    def prepare(self, frames: np.ndarray, limits: Mapping[str, float]) -> None:
        """Read our rig's frames at ``frames`` and the target's rest frames (nothing is created)."""
        angle_limits = _limit_array(limits, self.keyed)
        source_palm, source_fingers = _source_frames(self.rig, self.hand, self.layout, frames)
        source_world = hand_frames.world_rotation(self.rig)
        self.solve_inputs = (source_palm, source_fingers, source_world, angle_limits)
        self.target = hand_frames.target_hand(self.target_rig, self.target_names, self.pairs, self.layout, self.hand)
        self.read = sorted({self.target_names.index(name) for name in self.keyed_bones} | {self.target.palm_bone})

    def solve(self, posed: np.ndarray, basis: np.ndarray) -> np.ndarray:
        """``(T, K, 4)`` the keyed bones' pose rotations, given ``target_pose``'s evaluation."""
        if self.hand_basis is not None:
            basis = basis.copy()
            basis[:, self.target.hand] = self.hand_basis
        source_palm, source_fingers, source_world, angle_limits = self.solve_inputs
        return hand_transfer.transfer_rotations(
            source_palm, source_fingers, source_world, self.target, self.wrist, posed, basis, angle_limits
        )

    def write(self, channelbag: bpy.types.ActionChannelbag, frames: np.ndarray, action: bpy.types.Action) -> None:
        """Evaluate the target once, solve, and write this side's curves into ``channelbag``."""
        posed, basis = target_pose(self.target_rig, self.target_names, self.read, frames, action)
        self.evaluated = (posed, basis)
        # The hand's own pose, before the keys (``relative`` mode turns it).
        self.hand_basis = basis[:, self.target.hand] if self.wrist != "fingers" else None
        self.fcurves = _write_rotations(channelbag, self.keyed_bones, frames, self.solve(posed, basis))

    def settle(self, frames: np.ndarray, action: bpy.types.Action) -> None:
        """Solve again, the keys in place, until the bones above the keyed ones stop moving (constraints that follow
        the keys: a generated Rigify rig's ``DEF-hand``)."""
        for solves in range(2, MAX_SOLVES + 2):  # the number the next solve would be; the first is done
            posed, basis = target_pose(self.target_rig, self.target_names, self.read, frames, action, every_frame=True)
            if _settled(posed, self.evaluated[0]) and _settled(basis, self.evaluated[1]):
                return
            if solves > MAX_SOLVES:
                log.warning(
                    "%s: the bones above the mapped ones still move after %d solves", self.target_rig.name, MAX_SOLVES
                )
                return
            self.evaluated = (posed, basis)
            _overwrite_rotations(self.fcurves, frames, self.solve(posed, basis))

    def summary(self, start: int, end: int) -> str:
        """The report line of this side: the bones keyed, what the hand does, the frames and the map."""
        our_hand = blender_bone_names(self.hand)[0]
        keys_hand = self.wrist != "fingers"
        hand_note = f"the hand on {self.pairs[our_hand]} ({self.wrist})" if keys_hand else "the hand untouched"
        fingers = self.layout.fingers
        return (
            f"{self.target_rig.name}: {len(fingers)} finger bones keyed ({self.pairs[fingers[0]]} …), {hand_note}, "
            f"frames {start}–{end}, bone map {self.bone_map.name}"
        )


def _plan(
    source_rig: bpy.types.Object,
    hand: str,
    target_rig: bpy.types.Object,
    target_names: list[str],
    bone_map: BoneMap | None,
    wrist: str,
    report: Report,
) -> _HandBake:
    """``source_rig``'s side of a bake, checked against the target and the map (``retarget_capture``'s refusals)."""
    if bone_map is None:
        bone_map = detect_bone_map(target_rig, hand)
    keys_hand = wrist != "fingers"
    our_hand = blender_bone_names(hand)[0]
    pairs = rigify_arm.hand_control(target_rig, _checked_pairs(target_rig, bone_map, hand), hand, keys_hand, report)
    if keys_hand and our_hand not in pairs:
        raise RetargetError(f"bone map {bone_map.name} maps no hand bone ({our_hand}); wrist mode {wrist!r} keys it")
    layout = hand_frames.hand_layout(pairs, hand, target_rig.name)
    source_action = source_rig.animation_data.action if source_rig.animation_data else None
    if source_action is None:
        raise RetargetError(f"{source_rig.name} has no active action to retarget")
    if source_rig.animation_data.action_slot is None:
        raise RetargetError(
            f"{source_rig.name}: its action {source_action.name} has no slot assigned; pick one in the Action editor"
        )
    keyed = [our_hand] * keys_hand + list(layout.fingers)
    return _HandBake(source_rig, hand, target_rig, target_names, bone_map, pairs, layout, keyed, wrist, source_action)


def _source_frames(
    rig: bpy.types.Object, hand: str, layout: hand_frames.HandLayout, frames: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Our posed palm frame ``(T, 3, 3)`` and the posed anatomical frames of ``layout.fingers`` ``(T, N, 3, 3)``,
    our armature space, at ``frames``."""
    names = blender_bone_names(hand)
    posed = source_posed(rig, hand, frames)
    rest = rest_axes(rig, names)
    palm_rest = hand_frames.rest_palm(rig, names[0], layout.knuckles, hand)
    columns = [names.index(name) for name in layout.fingers]
    finger_rest = hand_frames.rest_finger_frames(rig, list(layout.fingers), layout.fingers, palm_rest, hand)
    return palm.carried(posed[:, 0], rest[0], palm_rest), palm.carried(posed[:, columns], rest[columns], finger_rest)


def _checked_pairs(target: bpy.types.Object, bone_map: BoneMap, hand: str) -> dict[str, str]:
    """``{our bone: target bone}`` of ``hand``'s side, each target bone present."""
    pairs = bone_map.for_hand(hand)
    if not pairs:
        raise RetargetError(f"bone map {bone_map.name} maps no {hand}-hand bones")
    missing = [theirs for theirs in pairs.values() if theirs not in target.data.bones]
    if missing:
        raise RetargetError(f"{target.name} lacks the bones {', '.join(missing)} that bone map {bone_map.name} names")
    return pairs


def _limit_array(limits: Mapping[str, float], keyed: list[str]) -> np.ndarray:
    """``(K,)`` the angle limit, radians, of each keyed bone (``keyed``, our names), ``inf`` where none is given."""
    return np.array([limits.get(ours, np.inf) for ours in keyed], dtype=np.float64)


def _write_rotations(
    channelbag: bpy.types.ActionChannelbag, bones: list[str], frames: np.ndarray, quats: np.ndarray
) -> list[bpy.types.FCurve]:
    """Four ``rotation_quaternion`` F-curves (w, x, y, z) per bone, grouped by bone, in ``bones`` order.

    Args:
        bones: ``(K,)`` target bone names.
        frames: ``(T,)`` Blender frames.
        quats: ``(T, K, 4)`` pose rotations (w, x, y, z).
    """
    fcurves = []
    for column, bone in enumerate(bones):
        group = channelbag.groups.new(bone)
        for component in range(4):
            fcurve = write_fcurve(channelbag, rotation_path(bone), component, frames, quats[:, column, component])
            fcurve.group = group
            fcurves.append(fcurve)
    return fcurves


def _overwrite_rotations(fcurves: list[bpy.types.FCurve], frames: np.ndarray, quats: np.ndarray) -> None:
    """New values for ``_write_rotations``' curves: ``quats`` ``(T, K, 4)`` in the same bone order."""
    for position, fcurve in enumerate(fcurves):
        set_keys(fcurve, frames, quats[:, position // 4, position % 4])


def _has_constraints(target: bpy.types.Object) -> bool:
    """Whether any pose bone has a constraint: then unmapped bones above mapped ones may follow the new keys."""
    return any(len(pose_bone.constraints) for pose_bone in target.pose.bones)


def _settled(now: np.ndarray, before: np.ndarray) -> bool:
    """Whether two evaluations (``(T, M, …)`` and ``(T or 1, M, …)``) agree within ``SETTLED``."""
    return bool(np.max(np.abs(now - before), initial=0.0) <= SETTLED)


def _undo(
    target: bpy.types.Object,
    previous: tuple[bpy.types.Action | None, bpy.types.ActionSlot | None] | None,
    fake_user: bool | None,
    track: bpy.types.NlaTrack | None,
    modes: dict[str, str],
) -> None:
    """Put back the target's rotation modes (``{bone: mode}``), NLA tracks and action assignment, in that order (the
    later steps touch the animation data, which is what can refuse)."""
    for name, mode in modes.items():
        target.pose.bones[name].rotation_mode = mode
    if track is not None:
        target.animation_data.nla_tracks.remove(track)
    if previous is None:
        target.animation_data_clear()
    else:
        target.animation_data.action = previous[0]
        if previous[0] is not None:
            target.animation_data.action_slot = previous[1]
            previous[0].use_fake_user = fake_user
