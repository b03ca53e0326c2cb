"""The hand rig in real Blender: bone names, hierarchy, rest placement and rolls; the skinned mesh, its UVs,
weights and β shape keys; the left-hand mirror; and a failed build that leaves nothing behind."""

import bpy
import numpy as np
import pytest
from mathutils import Quaternion

from addon.blender.rig import RigError, build_hand_rig
from addon.core import bone_space
from addon.core.hand_model import default_hand_model
from addon.core.skeleton import ARTICULATED_JOINTS, ARTICULATED_TAIL, JOINTS, blender_bone_names

BETA = np.array([0.8, -0.6, 0.4, -0.3, 0.5, -0.2, 0.3, 0.1, -0.4, 0.2])
MIRROR = {"right": np.eye(3), "left": bone_space.MIRROR_X}


def build(hand):
    return build_hand_rig(bpy.context.scene.collection, default_hand_model(), BETA, hand)


def expected_rest_joints(hand):
    """Rest joints in armature axes, from the hand model alone."""
    return bone_space.to_armature(default_hand_model().rest_joints(BETA) @ MIRROR[hand])


def evaluated_vertices(obj):
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = evaluated.to_mesh()
    co = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    normals = np.empty(3 * len(mesh.polygons), dtype=np.float32)
    mesh.polygons.foreach_get("normal", normals)
    evaluated.to_mesh_clear()
    return co.reshape(-1, 3).astype(np.float64), normals.reshape(-1, 3)


@pytest.mark.parametrize("hand", ["right", "left"])
def test_bone_names_hierarchy_and_rest_placement(hand):
    rig = build(hand)
    bones = rig.data.bones
    names = blender_bone_names(hand)
    assert [bone.name for bone in bones] == list(names)
    for bone, parent, joint in zip(bones, bone_space.ARTICULATED_PARENT, ARTICULATED_JOINTS, strict=True):
        assert (bone.parent.name if bone.parent else None) == (names[parent] if parent >= 0 else None)
        assert bone.use_connect == (JOINTS[joint].segment >= 2)
    rest = expected_rest_joints(hand)
    heads = np.array([bone.head_local for bone in bones])
    tails = np.array([bone.tail_local for bone in bones])
    assert np.max(np.abs(heads - rest[list(ARTICULATED_JOINTS)])) < 1e-6
    assert np.max(np.abs(tails - rest[ARTICULATED_TAIL])) < 1e-6
    world = np.array(rig.matrix_world.to_3x3()) @ bone_space.ARMATURE_FROM_CAMERA
    assert np.allclose(world, bone_space.CAMERA_TO_BLENDER, atol=1e-6)
    assert all(pose_bone.rotation_mode == "QUATERNION" for pose_bone in rig.pose.bones)


@pytest.mark.parametrize("hand", ["right", "left"])
def test_local_x_is_the_flexion_axis_on_every_bone(hand):
    rig = build(hand)
    axes = np.array([np.array(bone.matrix_local.to_3x3()) for bone in rig.data.bones])
    along = axes[..., 1]
    flexion = axes[..., 0]
    assert np.max(np.abs(np.sum(flexion * along, axis=-1))) < 1e-6
    # The fingers' flexion axis is dorsal × bone direction, the dorsal normal being the model frame's +y.
    dorsal = bone_space.to_armature([0.0, 1.0, 0.0])
    fingers = [a for a, joint in enumerate(ARTICULATED_JOINTS) if JOINTS[joint].finger not in (None, "thumb")]
    expected = np.cross(dorsal, along[fingers])
    expected /= np.linalg.norm(expected, axis=-1, keepdims=True)
    assert np.max(np.abs(flexion[fingers] - expected)) < 1e-5
    assert np.max(np.abs(axes - bone_space.bone_rest_axes(expected_rest_joints(hand), hand))) < 1e-5
    # A positive turn about local X curls every bone, the thumb's too, towards the palm.
    rest_tails = np.array([pose_bone.tail for pose_bone in rig.pose.bones])
    for pose_bone in rig.pose.bones:
        pose_bone.rotation_quaternion = Quaternion((1.0, 0.0, 0.0), 0.5)
    bpy.context.view_layer.update()
    for bone, pose_bone, rest_tail in zip(rig.data.bones, rig.pose.bones, rest_tails, strict=True):
        # Undo the parent's turn from rest to see this bone's own move.
        parent_turn = np.eye(3)
        if bone.parent is not None:
            parent_pose = np.array(rig.pose.bones[bone.parent.name].matrix.to_3x3())
            parent_turn = parent_pose @ np.array(bone.parent.matrix_local.to_3x3()).T
        own = parent_turn.T @ (np.array(pose_bone.tail) - np.array(pose_bone.head))
        rest_vector = rest_tail - np.array(bone.head_local)
        assert np.dot(own - rest_vector, dorsal) < 0.0, bone.name


@pytest.mark.parametrize("hand", ["right", "left"])
def test_mesh_uvs_weights_and_modifier(hand):
    rig = build(hand)
    model = default_hand_model()
    (mesh_object,) = rig.children
    mesh = mesh_object.data
    assert (len(mesh.vertices), len(mesh.polygons)) == (len(model.vertices), len(model.faces))
    corners = np.empty(3 * len(mesh.polygons), dtype=np.int32)
    mesh.polygons.foreach_get("vertices", corners)
    faces = model.faces[:, ::-1] if hand == "left" else model.faces
    assert np.array_equal(corners.reshape(-1, 3), faces)
    uv = np.empty(2 * len(mesh.loops), dtype=np.float32)
    mesh.uv_layers["UVMap"].uv.foreach_get("vector", uv)
    face_uvs = model.face_uvs[:, ::-1] if hand == "left" else model.face_uvs
    assert np.max(np.abs(uv.reshape(-1, 3, 2) - face_uvs)) < 1e-6
    assert [group.name for group in mesh_object.vertex_groups] == list(blender_bone_names(hand))
    weights = np.zeros((len(mesh.vertices), 16))
    for vertex in mesh.vertices:
        for element in vertex.groups:
            weights[vertex.index, element.group] = element.weight
    assert np.max(np.abs(weights - model.skin_weights)) < 1e-6
    (modifier,) = mesh_object.modifiers
    assert modifier.type == "ARMATURE" and modifier.object == rig and mesh_object.parent == rig


@pytest.mark.parametrize("hand", ["right", "left"])
def test_shape_keys_hold_beta_and_the_rest_mesh_is_the_model_at_beta(hand):
    rig = build(hand)
    model = default_hand_model()
    (mesh_object,) = rig.children
    keys = mesh_object.data.shape_keys.key_blocks
    assert [key.name for key in keys] == ["Basis", *(f"beta_{k}" for k in range(10))]
    assert np.allclose([key.value for key in keys[1:]], BETA, atol=1e-6)
    basis = np.empty(3 * len(keys[0].data), dtype=np.float32)
    keys[0].data.foreach_get("co", basis)
    template = bone_space.to_armature(model.rest_vertices() @ MIRROR[hand])
    assert np.max(np.abs(basis.reshape(-1, 3) - template)) < 1e-6
    vertices, _ = evaluated_vertices(mesh_object)
    expected = bone_space.to_armature(model.rest_vertices(BETA) @ MIRROR[hand])
    assert np.max(np.abs(vertices - expected)) < 1e-5


def test_left_mesh_is_the_mirror_with_outward_normals():
    right_object = build("right").children[0]
    left_object = build("left").children[0]
    right_vertices, right_normals = evaluated_vertices(right_object)
    left_vertices, left_normals = evaluated_vertices(left_object)
    mirror = bone_space.MIRROR_X  # the same reflection in armature axes: F and M are both diagonal
    assert np.max(np.abs(left_vertices - right_vertices @ mirror)) < 1e-6
    assert np.max(np.abs(left_normals - right_normals @ mirror)) < 1e-4


def test_failed_build_leaves_nothing_behind():
    before = {kind: len(getattr(bpy.data, kind)) for kind in ("objects", "armatures", "meshes", "shape_keys")}
    outside = bpy.data.collections.new("not linked to the scene")
    with pytest.raises(RigError, match="not in view layer"):
        build_hand_rig(outside, default_hand_model(), BETA)
    with pytest.raises(RigError, match="β must be 10 finite numbers"):
        build_hand_rig(bpy.context.scene.collection, default_hand_model(), BETA[:4])
    assert {kind: len(getattr(bpy.data, kind)) for kind in before} == before


def test_beta_beyond_the_slider_range_is_clipped_for_bones_and_mesh(caplog):
    wild = BETA * 30.0
    rig = build_hand_rig(bpy.context.scene.collection, default_hand_model(), wild)
    assert "clipped" in caplog.text
    clipped = np.clip(wild, -10.0, 10.0)
    keys = rig.children[0].data.shape_keys.key_blocks
    assert np.allclose([key.value for key in keys[1:]], clipped, atol=1e-6)
    rest = bone_space.to_armature(default_hand_model().rest_joints(clipped))
    assert (
        np.max(np.abs(np.array([bone.head_local for bone in rig.data.bones]) - rest[list(ARTICULATED_JOINTS)])) < 1e-5
    )


def test_build_leaves_the_users_mode_and_active_object_as_they_were():
    view_layer = bpy.context.view_layer
    assert build("right").name == "HandRig" and view_layer.objects.active is None
    user_rig = bpy.data.objects["HandRig"]
    view_layer.objects.active = user_rig
    bpy.ops.object.mode_set(mode="POSE")
    assert build("left").name == "HandRig.001"
    assert (bpy.context.mode, view_layer.objects.active) == ("POSE", user_rig)
    with pytest.raises(RigError, match="not in view layer"):
        build_hand_rig(bpy.data.collections.new("not linked to the scene"), default_hand_model(), BETA)
    assert (bpy.context.mode, view_layer.objects.active) == ("POSE", user_rig)
