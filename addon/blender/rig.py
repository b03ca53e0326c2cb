"""The hand rig: an armature of 16 bones built from the hand model at a fitted β, and its skinned mesh.

Bones (``skeleton.blender_bone_names``: ``hand.R``, ``thumb.01.R`` … ``little.03.R``) run from each articulated
joint to ``ARTICULATED_TAIL``; each finger's first bone hangs off the hand bone, the others are connected to
the bone before. Rolls follow ``core.bone_space``: local Y along the bone, local X the flexion axis on every
bone (a positive X turn curls into the palm), local Z palmar. Armature space is the capture camera's frame in
OpenGL axes (``bone_space.ARMATURE_FROM_CAMERA``; the hand-model rest frame mapped the same way at rest), metres;
the rig object is turned by ``bone_space.RIG_EULER`` (90° about X) into Blender's Z-up world.

The mesh child holds the β = 0 template as its Basis, one shape key per β direction (``beta_0`` …) set to the
fitted β, vertex groups named after the bones from the skinning weights, per-corner UVs and an Armature
modifier; the bones sit at the β joints, so the rest-pose mesh is ``model.rest_vertices(beta)``. A left rig is
the x-mirror (x → −x, in the hand-model frame) of a right-hand model, with ``.L`` names and faces wound the
other way.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass

import bpy
import numpy as np

from ..core import bone_space
from ..core.errors import HandMocapError
from ..core.hand_model import HandModel
from ..core.skeleton import ARTICULATED_JOINTS, ARTICULATED_TAIL, JOINTS, blender_bone_names

log = logging.getLogger(__name__)

SHAPE_KEY_RANGE = 10.0
"""Blender's widest shape-key slider range is [−10, 10]. A plausible hand lies well inside it (|β| ≲ 3); a β
beyond it (a shape fit on meaningless joints) is clipped to it, bones and mesh alike, with a warning."""


class RigError(HandMocapError, ValueError):
    """The rig cannot be built: a β of the wrong size, a hand side, or a collection outside the view layer."""


@dataclass(frozen=True)
class RigGeometry:
    """The arrays a rig is built from, in armature axes (metres), already mirrored when the sides differ.

    Attributes:
        rest_joints: ``(21, 3)`` joints at the fitted β.
        rest_axes: ``(16, 3, 3)`` each bone's rest rotation (``bone_space.bone_rest_axes``).
        vertices: ``(V, 3)`` the β = 0 template.
        shapedirs: ``(V, 3, S)`` vertex offsets per unit β.
        faces: ``(F, 3)`` triangles, counter-clockwise seen from outside.
        face_uvs: ``(F, 3, 2)`` per-corner UVs in the order of ``faces``, or ``None``.
        skin_weights: ``(V, 16)`` over ``ARTICULATED_JOINTS``.
    """

    rest_joints: np.ndarray
    rest_axes: np.ndarray
    vertices: np.ndarray
    shapedirs: np.ndarray
    faces: np.ndarray
    face_uvs: np.ndarray | None
    skin_weights: np.ndarray


def rig_geometry(model: HandModel, beta: np.ndarray, hand: str) -> RigGeometry:
    """The hand model at ``beta`` (``(S,)``) for a ``hand`` rig, x-mirrored when the sides differ."""
    if hand not in ("right", "left"):
        raise RigError(f"hand is {hand!r}; expected 'right' or 'left'")
    beta = np.asarray(beta, dtype=np.float64)
    if beta.shape != (model.num_betas,) or not np.all(np.isfinite(beta)):
        raise RigError(f"β must be {model.num_betas} finite numbers, got shape {beta.shape}")
    mirror = model.hand != hand
    to_armature = bone_space.ARMATURE_FROM_CAMERA @ (bone_space.MIRROR_X if mirror else np.eye(3))
    rest_joints = model.rest_joints(beta) @ to_armature.T
    faces = np.asarray(model.faces, dtype=np.int64)
    face_uvs = None if model.face_uvs is None else np.asarray(model.face_uvs, dtype=np.float64)
    if mirror:
        # A mirror turns the surface inside out; reversing each triangle's corners turns it back.
        faces = faces[:, ::-1]
        face_uvs = None if face_uvs is None else face_uvs[:, ::-1]
    return RigGeometry(
        rest_joints=rest_joints,
        rest_axes=bone_space.bone_rest_axes(rest_joints, hand),
        vertices=model.rest_vertices() @ to_armature.T,
        shapedirs=np.einsum("ij,vjs->vis", to_armature, model.shapedirs),
        faces=faces,
        face_uvs=face_uvs,
        skin_weights=np.asarray(model.skin_weights, dtype=np.float64),
    )


def rig_name(hand: str) -> str:
    """The name a new rig of ``hand`` takes (Build Rig's and a capture's): ``HandRig.R`` or ``HandRig.L``."""
    return f"HandRig.{'R' if hand == 'right' else 'L'}"


def build_hand_rig(
    collection: bpy.types.Collection, model: HandModel, beta: np.ndarray, hand: str = "right", name: str = "HandRig"
) -> bpy.types.Object:
    """Build the armature and its skinned mesh (module docstring) and link both into ``collection``.

    Args:
        collection: a collection in the current view layer (edit mode needs the armature there).
        model: the hand model.
        beta: ``(S,)`` fitted shape; the bones sit at ``model.rest_joints(beta)`` and the shape keys hold β
            (clipped to ``SHAPE_KEY_RANGE``).
        hand: ``"right"`` or ``"left"``.
        name: the armature object's name (Blender adds ``.001`` … when taken); the mesh is ``<name>_mesh``.

    Returns:
        The armature object, in object mode. The active object and the user's mode are left as they were
        (``edit_mode``), after a failure too; on failure nothing it created is left in ``bpy.data``.
    """
    beta = np.asarray(beta, dtype=np.float64)
    if np.any(np.abs(beta) > SHAPE_KEY_RANGE):
        log.warning("β %s leaves the shape-key range ±%g; clipped to it", np.round(beta, 2).tolist(), SHAPE_KEY_RANGE)
        beta = np.clip(beta, -SHAPE_KEY_RANGE, SHAPE_KEY_RANGE)
    geometry = rig_geometry(model, beta, hand)
    created: list[bpy.types.ID] = []
    try:
        armature = bpy.data.armatures.new(name)
        created.append(armature)
        rig = bpy.data.objects.new(name, armature)
        created.append(rig)
        collection.objects.link(rig)
        rig.rotation_euler = bone_space.RIG_EULER
        bone_names = _build_bones(rig, geometry, blender_bone_names(hand))
        for pose_bone in rig.pose.bones:
            pose_bone.rotation_mode = "QUATERNION"
        mesh_object = _build_mesh(collection, rig, geometry, bone_names, beta, f"{name}_mesh", created)
    except BaseException:
        bpy.data.batch_remove(created)
        raise
    log.debug("built %s (%s hand) with mesh %s", rig.name, hand, mesh_object.name)
    return rig


def _build_bones(rig: bpy.types.Object, geometry: RigGeometry, names: tuple[str, ...]) -> list[str]:
    """One edit-mode pass: bones with head, tail and roll, then parents. Returns the names Blender gave."""
    with edit_mode(rig) as edit_bones:
        heads = geometry.rest_joints[list(ARTICULATED_JOINTS)]
        tails = geometry.rest_joints[ARTICULATED_TAIL]
        bones = []
        for bone_name, head, tail, axes in zip(names, heads, tails, geometry.rest_axes, strict=True):
            bone = edit_bones.new(bone_name)
            bone.head, bone.tail = head.tolist(), tail.tolist()
            bone.align_roll(axes[:, 2].tolist())  # local Z palmar, hence local X the flexion axis
            bones.append(bone)
        for bone, parent, joint in zip(bones, bone_space.ARTICULATED_PARENT, ARTICULATED_JOINTS, strict=True):
            if parent >= 0:
                bone.parent = bones[parent]
                # A finger's second and third bones start where the previous one ends.
                bone.use_connect = JOINTS[joint].segment >= 2
        return [bone.name for bone in bones]


@contextlib.contextmanager
def edit_mode(rig: bpy.types.Object) -> Iterator[bpy.types.ArmatureEditBones]:
    """``rig``'s edit bones in edit mode for the block; then the user's active object and mode again, after a
    failure too.

    Blender edits one object's data at a time, so a user in Pose or Edit mode (on another object) leaves it for
    the block and re-enters it on the object that was active; with multi-object editing Blender re-enters the
    selected objects of its kind, so one that shared the mode without being selected stays in Object mode.
    """
    view_layer = bpy.context.view_layer
    previous_active = view_layer.objects.active
    previous_mode = "OBJECT" if previous_active is None else previous_active.mode
    if bpy.context.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    try:
        try:
            view_layer.objects.active = rig
        except RuntimeError:
            raise RigError(f"{rig.name}: its collection is not in view layer {view_layer.name!r}") from None
        bpy.ops.object.mode_set(mode="EDIT")
        yield rig.data.edit_bones
    finally:
        if bpy.context.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        view_layer.objects.active = previous_active
        if previous_mode != "OBJECT":
            _reenter(previous_active, previous_mode)


def _reenter(obj: bpy.types.Object, mode: str) -> None:
    """Put the active ``obj`` back in ``mode`` (an ``Object.mode``); a refusal is logged, not raised, so that it
    neither fails a finished build nor hides the error of a failed one."""
    try:
        bpy.ops.object.mode_set(mode=mode)
    except RuntimeError as error:
        log.warning("%s: could not return to %s mode, left in Object mode (%s)", obj.name, mode.title(), error)


def _build_mesh(
    collection: bpy.types.Collection,
    rig: bpy.types.Object,
    geometry: RigGeometry,
    bone_names: list[str],
    beta: np.ndarray,
    name: str,
    created: list[bpy.types.ID],
) -> bpy.types.Object:
    mesh = bpy.data.meshes.new(name)
    created.append(mesh)
    mesh.from_pydata(geometry.vertices.tolist(), [], geometry.faces.tolist())
    if geometry.face_uvs is not None:
        # from_pydata lays loops out face by face, corner by corner: the order of face_uvs.
        mesh.uv_layers.new(name="UVMap").uv.foreach_set("vector", geometry.face_uvs.astype(np.float32).ravel())
    mesh.shade_smooth()
    mesh.validate()
    mesh_object = bpy.data.objects.new(name, mesh)
    created.append(mesh_object)
    collection.objects.link(mesh_object)
    mesh_object.parent = rig
    for column, bone_name in enumerate(bone_names):
        group = mesh_object.vertex_groups.new(name=bone_name)
        weights = geometry.skin_weights[:, column]
        for vertex in np.flatnonzero(weights > 1e-6).tolist():
            group.add([vertex], float(weights[vertex]), "REPLACE")
    mesh_object.shape_key_add(name="Basis", from_mix=False)
    for k in range(geometry.shapedirs.shape[-1]):
        key = mesh_object.shape_key_add(name=f"beta_{k}", from_mix=False)
        key.data.foreach_set("co", (geometry.vertices + geometry.shapedirs[..., k]).astype(np.float32).ravel())
        key.slider_min, key.slider_max = -SHAPE_KEY_RANGE, SHAPE_KEY_RANGE
        key.value = float(beta[k])
    modifier = mesh_object.modifiers.new(name="Armature", type="ARMATURE")
    modifier.object = rig
    return mesh_object
