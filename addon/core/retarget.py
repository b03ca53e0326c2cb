"""Retargeting a captured hand onto another rig: bone maps as data, their detection and their files (no bpy).

A **bone map** pairs our 16 bones (``skeleton.blender_bone_names``, both sides: ``hand.R``, ``index.01.L`` …) with a
target rig's bone names. The presets are derived from each rig family's naming pattern (finger × segment × side):
Rigify (the generated rig's FK controls, ``hand_fk.R`` and the metarig's finger names; the metarig itself, with
``hand.R``; the ``ORG-`` and ``DEF-`` layers), Mixamo (``mixamorig:LeftHandIndex1``, any namespace or none), the
Unreal Mannequin (``index_01_l``) and VRM / VRoid (``J_Bip_L_Index1``). Segment 1 is the bone that starts at a
finger's first articulated joint: the thumb's CMC (the thumb metacarpal, every family's ``thumb 1``) and the
proximal phalanx of the others.

The transfer of the rotations through a map is ``core.hand_transfer``'s.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from .errors import HandMocapError
from .skeleton import ARTICULATED_JOINTS, FINGERS, JOINT_INDEX, JOINTS, blender_bone_names

log = logging.getLogger(__name__)

SIDES: tuple[str, ...] = ("right", "left")
BONE_MAP_FORMAT = "handmocap.bone_map"
"""The ``format`` field of a bone-map JSON file; ``version`` is ``BONE_MAP_VERSION``."""
BONE_MAP_VERSION = 1
DETECTION_THRESHOLD = 0.75
"""The share of one side's 16 bones a preset must find in a rig to be picked."""

OUR_BONES: tuple[str, ...] = tuple(name for side in SIDES for name in blender_bone_names(side))
"""(32,) our bone names, right hand then left, each in ``ARTICULATED_JOINTS`` order."""


class RetargetError(HandMocapError, ValueError):
    """A bone map that does not fit (unknown bones, no preset found, a malformed file) or a rig that cannot take it."""


@dataclass(frozen=True)
class BoneMap:
    """Our bone names → a target rig's bone names.

    Attributes:
        name: the preset's key or the custom map's name.
        label: what the UI shows.
        bones: ``{our bone: target bone}``, any subset of ``OUR_BONES``; target names are unique.
    """

    name: str
    label: str
    bones: Mapping[str, str]

    def for_hand(self, hand: str) -> dict[str, str]:
        """The pairs of one side (``"right"`` or ``"left"``), in ``ARTICULATED_JOINTS`` order."""
        return {ours: self.bones[ours] for ours in blender_bone_names(hand) if ours in self.bones}

    def restricted(self, target_names: Iterable[str]) -> BoneMap:
        """The pairs whose target bone is among ``target_names``."""
        present = set(target_names)
        return BoneMap(
            self.name, self.label, {ours: theirs for ours, theirs in self.bones.items() if theirs in present}
        )

    def in_namespace(self, namespace: str) -> BoneMap:
        """Target names moved into ``namespace`` (``"mixamorig1:"``; ``""`` for none), replacing any they had."""
        bones = {ours: namespace + theirs.rpartition(":")[2] for ours, theirs in self.bones.items()}
        return BoneMap(self.name, self.label, bones)


@dataclass(frozen=True)
class _Naming:
    """A rig family's pattern: ``hand`` and ``finger`` are ``str.format`` templates over ``side``, ``finger`` and
    ``segment`` (1..3 from the palm)."""

    label: str
    hand: str
    finger: str
    fingers: Mapping[str, str]
    sides: Mapping[str, str]

    def bone_map(self, name: str) -> BoneMap:
        bones = {}
        for side in SIDES:
            for joint, ours in zip(ARTICULATED_JOINTS, blender_bone_names(side), strict=True):
                info, tag = JOINTS[joint], self.sides[side]
                if info.finger is None:
                    bones[ours] = self.hand.format(side=tag)
                else:
                    bones[ours] = self.finger.format(side=tag, finger=self.fingers[info.finger], segment=info.segment)
        return BoneMap(name, self.label, bones)


def _fingers(*names: str) -> dict[str, str]:
    return dict(zip(FINGERS, names, strict=True))


_RIGIFY_FINGERS = _fingers("thumb", "f_index", "f_middle", "f_ring", "f_pinky")
_DOT_SIDES = {"right": "R", "left": "L"}
_NAMINGS: dict[str, _Naming] = {
    "rigify": _Naming(
        "Rigify FK controls", "hand_fk.{side}", "{finger}.{segment:02d}.{side}", _RIGIFY_FINGERS, _DOT_SIDES
    ),
    "rigify_metarig": _Naming(
        "Rigify metarig", "hand.{side}", "{finger}.{segment:02d}.{side}", _RIGIFY_FINGERS, _DOT_SIDES
    ),
    "rigify_org": _Naming(
        "Rigify ORG bones", "ORG-hand.{side}", "ORG-{finger}.{segment:02d}.{side}", _RIGIFY_FINGERS, _DOT_SIDES
    ),
    "rigify_def": _Naming(
        "Rigify DEF bones", "DEF-hand.{side}", "DEF-{finger}.{segment:02d}.{side}", _RIGIFY_FINGERS, _DOT_SIDES
    ),
    "mixamo": _Naming(
        "Mixamo",
        "mixamorig:{side}Hand",
        "mixamorig:{side}Hand{finger}{segment}",
        _fingers("Thumb", "Index", "Middle", "Ring", "Pinky"),
        {"right": "Right", "left": "Left"},
    ),
    "unreal": _Naming(
        "Unreal Mannequin",
        "hand_{side}",
        "{finger}_{segment:02d}_{side}",
        _fingers("thumb", "index", "middle", "ring", "pinky"),
        {"right": "r", "left": "l"},
    ),
    "vrm": _Naming(
        "VRM / VRoid",
        "J_Bip_{side}_Hand",
        "J_Bip_{side}_{finger}{segment}",
        _fingers("Thumb", "Index", "Middle", "Ring", "Little"),
        _DOT_SIDES,
    ),
}
PRESETS: dict[str, BoneMap] = {name: naming.bone_map(name) for name, naming in _NAMINGS.items()}
"""The preset maps by key, in the order detection prefers on a tie: a generated Rigify rig holds its FK controls
(``hand_fk.R``, ``f_index.01.R`` …), which are the ones to animate, and the ``ORG-`` and ``DEF-`` bones that follow
them through constraints, all with 16 bones a side; its metarig has ``hand.R`` and no ``hand_fk.R``."""


def detect_bone_map(
    target_names: Iterable[str], rig_name: str = "rig", hand: str | None = None, threshold: float = DETECTION_THRESHOLD
) -> BoneMap:
    """The preset that fits a rig's bone names best, restricted to the bones the rig has.

    A preset whose names carry a namespace (Mixamo's ``mixamorig:``) is tried in every namespace the names use
    (``mixamorig1:`` …) and in none (``RightHandIndex1``). Each is scored by the share of one side's 16 bones it
    finds (the better side, or ``hand``'s); on a tie the earlier preset in ``PRESETS`` wins.

    Raises:
        RetargetError: when no preset reaches ``threshold``; the message names the rig and lists, for each preset,
        an example bone looked for and how many it found.
    """
    names = set(target_names)
    namespaces = [*sorted({name.rpartition(":")[0] + ":" for name in names if ":" in name}), ""]
    sides = SIDES if hand is None else (hand,)
    best: tuple[float, BoneMap] | None = None
    found: dict[tuple[str, str], int] = {}
    for preset in PRESETS.values():
        for namespace in namespaces if ":" in preset.bones["hand.R"] else [""]:
            candidate = preset.in_namespace(namespace)
            for side in sides:
                count = sum(theirs in names for theirs in candidate.for_hand(side).values())
                found[preset.name, side] = max(found.get((preset.name, side), 0), count)
                score = count / len(ARTICULATED_JOINTS)
                if best is None or score > best[0]:
                    best = (score, candidate)
    if best is None or best[0] < threshold:
        # Said for one hand: ``hand``, else the side more of whose bones were found (the right on a tie).
        side = max(sides, key=lambda side: sum(found[key, side] for key in PRESETS))
        index = blender_bone_names(side)[ARTICULATED_JOINTS.index(JOINT_INDEX["index_mcp"])]
        looked_for = "; ".join(
            f"{preset.label}: {preset.bones[index]} … ({found[key, side]} of 16 found)"
            for key, preset in PRESETS.items()
        )
        raise RetargetError(
            f"{rig_name}: no bone map fits its {len(names)} bones (looked for {side}-hand bones: {looked_for}); "
            "make a custom bone map"
        )
    log.info("%s: bone map %s fits %.0f%% of a hand", rig_name, best[1].name, 100.0 * best[0])
    return best[1].restricted(names)


# --- JSON files ---------------------------------------------------------------------------------------------------


def bone_map_to_json(bone_map: BoneMap) -> str:
    """The JSON text of a map: ``{"format", "version", "name", "label", "bones": {our bone: target bone}}``."""
    document = {
        "format": BONE_MAP_FORMAT,
        "version": BONE_MAP_VERSION,
        "name": bone_map.name,
        "label": bone_map.label,
        "bones": {ours: bone_map.bones[ours] for ours in OUR_BONES if ours in bone_map.bones},
    }
    return json.dumps(document, indent=2, ensure_ascii=False) + "\n"


def bone_map_from_json(text: str, source: str = "bone map") -> BoneMap:
    """Parse and check a map's JSON text (``bone_map_to_json``'s layout); ``source`` names it in errors.

    Raises:
        RetargetError: malformed JSON, another format, unknown bones of ours (named), empty or repeated targets.
    """
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise RetargetError(f"{source}: not JSON ({error})") from None
    if not isinstance(document, dict) or document.get("format") != BONE_MAP_FORMAT:
        raise RetargetError(f"{source}: not a bone map (its 'format' must be {BONE_MAP_FORMAT!r})")
    if document.get("version") != BONE_MAP_VERSION:
        raise RetargetError(f"{source}: bone map version {document.get('version')!r}; this add-on reads version 1")
    name = str(document.get("name") or Path(source).stem)
    return checked_bone_map(name, document.get("bones"), str(document.get("label") or name), source)


def checked_bone_map(name: str, bones: object, label: str | None = None, source: str = "bone map") -> BoneMap:
    """A ``BoneMap`` from ``{our bone: target bone}`` after checking it; ``source`` names it in errors.

    Raises:
        RetargetError: not a non-empty mapping, unknown bones of ours (named), empty or repeated target names.
    """
    if not isinstance(bones, Mapping) or not bones:
        raise RetargetError(f"{source}: 'bones' must be a non-empty object {{our bone: target bone}}")
    unknown = [ours for ours in bones if ours not in OUR_BONES]
    if unknown:
        raise RetargetError(
            f"{source}: unknown source bones {', '.join(map(repr, unknown))}; ours are hand.R, thumb.01.R … little.03.L"
        )
    empty = [ours for ours, theirs in bones.items() if not isinstance(theirs, str) or not theirs]
    if empty:
        raise RetargetError(f"{source}: no target bone name for {', '.join(empty)}")
    targets = list(bones.values())
    repeated = sorted({theirs for theirs in targets if targets.count(theirs) > 1})
    if repeated:
        raise RetargetError(f"{source}: target bones {', '.join(repeated)} are mapped more than once")
    return BoneMap(name, label or name, dict(bones))


def write_bone_map(bone_map: BoneMap, path: str | Path) -> Path:
    """Write a map as JSON (UTF-8) at ``path``, creating its folder; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(bone_map_to_json(bone_map), encoding="utf-8")
    return path


def read_bone_map(path: str | Path) -> BoneMap:
    """Read and check a bone-map JSON file (``bone_map_from_json``)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise RetargetError(f"{path}: cannot read the bone map ({error})") from None
    return bone_map_from_json(text, str(path))
