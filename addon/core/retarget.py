"""Retargeting a captured hand onto another rig: bone maps as data, their detection and files, and the maths (no bpy).

A **bone map** pairs our 16 bones (``skeleton.blender_bone_names``, both sides: ``hand.R``, ``index.01.L`` …) with a
target rig's bone names. The presets are derived from each rig family's naming pattern (finger × segment × side):
Rigify (the generated rig's FK controls, ``hand_fk.R`` and the metarig's finger names; the metarig itself, with
``hand.R``; the ``ORG-`` and ``DEF-`` layers), Mixamo (``mixamorig:LeftHandIndex1``, any namespace or none), the
Unreal Mannequin (``index_01_l``) and VRM / VRoid (``J_Bip_L_Index1``). Segment 1 is the bone that starts at a
finger's first articulated joint: the thumb's CMC (the thumb metacarpal, every family's ``thumb 1``) and the
proximal phalanx of the others.

**Transfer.** Rotations are ``(3, 3)`` matrices acting on column vectors or (w, x, y, z) quaternions; a bone's
frame has its local Y running head → tail (Blender's rule). See ``retarget_rotations`` for the derivation.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import rotations
from .errors import HandMocapError
from .skeleton import ARTICULATED_JOINTS, FINGERS, JOINTS, blender_bone_names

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
    found: dict[str, int] = {}
    for preset in PRESETS.values():
        for namespace in namespaces if ":" in preset.bones["hand.R"] else [""]:
            candidate = preset.in_namespace(namespace)
            count = max(sum(theirs in names for theirs in candidate.for_hand(side).values()) for side in sides)
            found[preset.name] = max(found.get(preset.name, 0), count)
            score = count / len(ARTICULATED_JOINTS)
            if best is None or score > best[0]:
                best = (score, candidate)
    if best is None or best[0] < threshold:
        looked_for = "; ".join(
            f"{preset.label}: {preset.bones['index.01.L']} … ({found[key]} of 16 found)"
            for key, preset in PRESETS.items()
        )
        raise RetargetError(
            f"{rig_name}: no bone map fits its {len(names)} bones (looked for {looked_for}); make a custom bone map"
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


# --- transfer maths -----------------------------------------------------------------------------------------------


def roll_compensation(source_rest: np.ndarray, target_rest: np.ndarray) -> np.ndarray:
    """``(N, 4)`` the turn ``K`` about local Y that carries our rest bone frame to the target's roll.

    ``D = S⁻¹ T`` is the target rest frame seen from ours; its swing–twist split ``D = swing · twist(Y)`` (twist =
    the normalised (w, 0, y, 0) part) leaves ``K = twist``: ``S · K`` keeps our bone direction and takes the
    target's X axis carried onto our direction along the shortest arc (undefined for opposite directions, where
    ``K`` is the identity).

    Args:
        source_rest: ``(N, 3, 3)`` our bones' rest frames in world space.
        target_rest: ``(N, 3, 3)`` the mapped target bones' rest frames in world space.
    """
    relative = rotations.from_matrix(np.swapaxes(source_rest, -1, -2) @ target_rest)
    return rotations.normalize(relative * np.array([1.0, 0.0, 1.0, 0.0]))


def clamp_angle(q: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """``(..., 4)`` rotations with their angle cut to ``limit`` (``(...,)`` radians, ``inf`` for none), same axis."""
    q = rotations.canonical(rotations.normalize(q))
    half = np.minimum(np.arccos(np.clip(q[..., 0], -1.0, 1.0)), 0.5 * np.asarray(limit, dtype=np.float64))
    axis = q[..., 1:] / np.maximum(np.linalg.norm(q[..., 1:], axis=-1, keepdims=True), 1e-12)
    return np.concatenate((np.cos(half)[..., None], np.sin(half)[..., None] * axis), axis=-1)


def posed_rotations(rest: np.ndarray, parents: Sequence[int], local: np.ndarray) -> np.ndarray:
    """Blender's pose evaluation, rotations only: ``(T, M, 3, 3)`` armature-space posed bone frames.

    ``P_b = P_p · B_p⁻¹ B_b · L_b`` (``P_b = B_b L_b`` at a root), with ``B`` the rest frames (``Bone.matrix_local``).

    Args:
        rest: ``(M, 3, 3)`` rest frames, armature space.
        parents: ``(M,)`` parent index, ``-1`` for a root; parents precede children.
        local: ``(T, M, 4)`` pose-bone rotations (``rotation_quaternion``).
    """
    local = rotations.to_matrix(local)
    posed = np.empty_like(local)
    for bone, parent in enumerate(parents):
        offset = rest[bone] if parent < 0 else posed[:, parent] @ rest[parent].T @ rest[bone]
        posed[:, bone] = offset @ local[:, bone]
    return posed


def retarget_rotations(
    source_posed: np.ndarray,
    source_world: np.ndarray,
    source_rest: np.ndarray,
    target_rest: np.ndarray,
    target_parents: Sequence[int],
    target_world: np.ndarray,
    mapped: Sequence[int],
    target_posed: np.ndarray,
    target_basis: np.ndarray,
    limits: np.ndarray | None = None,
) -> np.ndarray:
    """Pose-bone quaternions for the mapped target bones so that each points where its source bone points.

    Derivation. ``W_s``, ``W_t`` are the rigs' world rotations, ``R_b(t)`` our posed bone frame and ``S_b = W_s B^s_b``,
    ``T_b = W_t B^t_b`` the rest frames in world space. Rest poses differ (curl, rolls, lengths), so the target cannot
    copy our turn from rest; it copies our posed frame instead, corrected only about the bone's own axis:
    world posed target frame ``= W_s R_b(t) K_b`` with ``K_b`` the roll compensation (``roll_compensation`` of
    ``S_b``, ``T_b``). ``K_b`` turns about local Y, so the target's Y (head → tail) is ``W_s R_b(t) e_y``: our
    direction exactly, on every frame, whatever the lengths. In the target's armature space that frame is
    ``P*_b = W_t⁻¹ W_s R_b(t) K_b``, and Blender's ``P_b = P_p B_p⁻¹ B_b L_b`` gives the pose rotation
    ``L_b = B_b⁻¹ B_p P_p⁻¹ P*_b``, with ``P_p`` the parent's actual posed frame: solved before it when mapped,
    ``P_p = P_q B_q⁻¹ B_p L_p`` from its own pose rotation when it hangs below a mapped bone (a Rigify palm bone),
    or the evaluated frame when nothing above it is mapped (an arm). A limit cuts ``L_b``'s angle; the bone's
    frame is then recomputed from the cut ``L_b``, so the bones below still point where ours do.

    Args:
        source_posed: ``(T, N, 3, 3)`` our posed frame of the source bone of each pair, our armature space.
        source_world: ``(3, 3)`` our rig's world rotation.
        source_rest: ``(N, 3, 3)`` our rest frames of those bones, armature space.
        target_rest: ``(M, 3, 3)`` the target's rest frames of all its bones, armature space.
        target_parents: ``(M,)`` parent index, ``-1`` for a root; parents precede children.
        target_world: ``(3, 3)`` the target's world rotation.
        mapped: ``(N,)`` target bone index of each pair (the pairs are the columns of ``source_posed``).
        target_posed: ``(T or 1, M, 3, 3)`` evaluated posed frames; read for unmapped bones with no mapped ancestor.
        target_basis: ``(T or 1, M, 4)`` pose-bone rotations; read for unmapped bones below a mapped bone.
        limits: ``(N,)`` the largest angle (radians) of each pair's pose rotation, ``inf`` for none.

    Returns:
        ``(T, N, 4)`` unit (w, x, y, z) pose rotations in pair order, ``w ≥ 0`` on the first frame and continuous in
        time (``rotations.make_continuous``).
    """
    source_posed = np.asarray(source_posed, dtype=np.float64)
    frames = source_posed.shape[0]
    limits = np.full(len(mapped), np.inf) if limits is None else np.asarray(limits, dtype=np.float64)
    keep = rotations.to_matrix(roll_compensation(source_world @ source_rest, target_world @ target_rest[list(mapped)]))
    wanted = target_world.T @ source_world @ source_posed @ keep
    column = {int(bone): pair for pair, bone in enumerate(mapped)}
    needed = _with_ancestors(mapped, target_parents)
    basis = rotations.to_matrix(np.broadcast_to(target_basis, (frames, *np.shape(target_basis)[1:])))
    evaluated = np.broadcast_to(target_posed, (frames, *np.shape(target_posed)[1:]))
    below_mapped = np.zeros(len(target_parents), dtype=bool)
    posed: dict[int, np.ndarray] = {}
    result = np.empty((frames, len(mapped), 4))
    for bone, parent in enumerate(target_parents):
        if bone not in needed:
            continue
        below_mapped[bone] = parent >= 0 and (below_mapped[parent] or parent in column)
        offset = target_rest[bone] if parent < 0 else posed[parent] @ target_rest[parent].T @ target_rest[bone]
        if bone in column:
            pair = column[bone]
            local = rotations.from_matrix(np.swapaxes(offset, -1, -2) @ wanted[:, pair])
            result[:, pair] = clamp_angle(local, limits[pair])
            posed[bone] = offset @ rotations.to_matrix(result[:, pair])
        elif below_mapped[bone]:
            posed[bone] = offset @ basis[:, bone]
        else:
            posed[bone] = evaluated[:, bone]
    return rotations.make_continuous(rotations.canonical(result), axis=0)


def _with_ancestors(bones: Sequence[int], parents: Sequence[int]) -> set[int]:
    needed: set[int] = set()
    for bone in bones:
        while bone >= 0 and bone not in needed:
            needed.add(int(bone))
            bone = int(parents[bone])
    return needed
