"""Our quaternion maths (addon/core/rotations.py) agrees with Blender's own mathutils.

Blender's ``Quaternion`` is (w, x, y, z) and ``a @ b`` applies ``b`` first, as ours; a pose bone's
rotation is applied as ``Matrix @ vector`` on column vectors. If any of that drifted, every keyframe
written later would be wrong.
"""

import bpy
import numpy as np
from mathutils import Matrix, Quaternion, Vector

from addon.core import rotations


def random_quats(count):
    return rotations.canonical(rotations.normalize(np.random.default_rng(3).normal(size=(count, 4))))


def test_matrix_and_product_match_mathutils():
    q = random_quats(40)
    for a, b in zip(q[:20], q[20:], strict=True):
        qa, qb = Quaternion(a), Quaternion(b)
        assert np.allclose(np.array(qa.to_matrix()), rotations.to_matrix(a), atol=1e-6)
        product = rotations.multiply(a, b)
        assert np.allclose(np.array(qa @ qb), product, atol=1e-6) or np.allclose(np.array(qa @ qb), -product, atol=1e-6)
        vector = np.array([0.3, -1.2, 0.7])
        assert np.allclose(np.array(qa @ Vector(vector)), rotations.rotate(a, vector), atol=1e-6)


def test_matrix_to_quaternion_and_axis_angle_match_mathutils():
    for q in random_quats(20):
        matrix = Matrix(rotations.to_matrix(q).tolist())
        blender = np.array(matrix.to_quaternion())
        ours = rotations.from_matrix(rotations.to_matrix(q))
        assert np.allclose(rotations.canonical(blender), ours, atol=1e-6)
        axis, angle = Quaternion(q).to_axis_angle()
        assert np.allclose(np.array(axis) * angle, rotations.to_axis_angle(q), atol=1e-5)


def test_pose_bone_quaternion_turns_the_bone_as_our_rotate():
    """A bone along +Y with a pose quaternion: its evaluated tail is rest tail rotated by our maths."""
    armature = bpy.data.armatures.new("rig")
    rig = bpy.data.objects.new("rig", armature)
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    bone = armature.edit_bones.new("bone")
    bone.head, bone.tail, bone.roll = (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 0.0
    bpy.ops.object.mode_set(mode="OBJECT")
    q = random_quats(1)[0]
    pose_bone = rig.pose.bones["bone"]
    pose_bone.rotation_mode = "QUATERNION"
    pose_bone.rotation_quaternion = q
    bpy.context.view_layer.update()
    # With zero roll along +Y the bone's rest axes are the armature's, so the local rotation is global.
    assert np.allclose(np.array(pose_bone.tail), rotations.rotate(q, np.array([0.0, 1.0, 0.0])), atol=1e-6)
