"""Render ``docs/retarget_rigify.png``: one frame of the bundled sample's ground truth on our hand rig (left) and
retargeted onto a generated Rigify rig with the default wrist mode, fingers only (right), each seen from its palm
side with the fingers up.

    .venv/bin/python -m docs.render_retarget_rigify [--frame 41] [--out docs/retarget_rigify.png]

A generated Rigify rig has no mesh, so its right hand's deform bones get one box each, weighted to that bone alone.
Rendered headless with Workbench, two 400 × 400 views side by side.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("BLENDER_USER_RESOURCES", str(Path(__file__).resolve().parents[1] / ".blender_user"))

import bpy  # after the user folder is redirected
import numpy as np
from mathutils import Matrix, Vector

from addon.blender.keyframes import write_capture_action
from addon.blender.retarget import retarget_capture
from addon.blender.rig import build_hand_rig
from addon.core.assets import SAMPLE_TRUTH, asset_path
from addon.core.capture_result import CaptureResult
from addon.core.hand_model import default_hand_model

SIZE = 400


def generated_rigify() -> bpy.types.Object:
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    metarig = bpy.context.active_object
    bpy.ops.pose.rigify_generate()
    bpy.data.objects.remove(metarig)
    return bpy.data.objects["rig"]


def bone_boxes(rig: bpy.types.Object, names: list[str], hand: str, knuckles: tuple[str, str]) -> bpy.types.Object:
    """A mesh of one box per named bone (rest pose, tapering to its tail), each weighted to its bone alone; the
    ``hand`` bone's box a slab spanning the ``knuckles`` bones' heads."""
    bones = rig.data.bones
    spread = Vector(bones[knuckles[1]].head_local) - Vector(bones[knuckles[0]].head_local)
    vertices, faces, groups = [], [], []
    for name in names:
        bone = bones[name]
        along = Vector(bone.tail_local - bone.head_local).normalized()
        if name == hand:
            across = (spread - spread.dot(along) * along).normalized()
            half = (0.55 * spread.length, 0.009)
        else:
            across = bone.matrix_local.to_3x3().col[0]
            half = (0.26 * min(bone.length, 0.035),) * 2
        depth = across.cross(along)
        start = len(vertices)
        for end, taper in ((Vector(bone.head_local), 1.0), (Vector(bone.tail_local), 0.8)):
            for sx, sz in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                vertices.append(end + (sx * half[0] * across + sz * half[1] * depth) * taper)
        faces += [[start + i for i in quad] for quad in
                  ((0, 1, 2, 3), (4, 7, 6, 5), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0))]  # fmt: skip
        groups.append((name, list(range(start, start + 8))))
    mesh = bpy.data.meshes.new("rigify_hand")
    mesh.from_pydata([tuple(vertex) for vertex in vertices], [], faces)
    boxes = bpy.data.objects.new("rigify_hand", mesh)
    bpy.context.scene.collection.objects.link(boxes)
    boxes.parent = rig
    for name, indices in groups:
        boxes.vertex_groups.new(name=name).add(indices, 1.0, "REPLACE")
    boxes.modifiers.new("Armature", "ARMATURE").object = rig
    return boxes


def palm_view(rig: bpy.types.Object, hand: str, index: str, little: str, distance: float) -> Matrix:
    """A camera's world matrix on the palm side of the posed hand, looking at the palm, the fingers up."""
    world = rig.matrix_world
    bones = rig.pose.bones
    wrist, tail = world @ bones[hand].head, world @ bones[hand].tail
    knuckles = world @ bones[index].head, world @ bones[little].head
    along = (tail - wrist).normalized()
    normal = (knuckles[0] - wrist).cross(knuckles[1] - wrist)  # the palm side of a right hand
    normal = (normal - normal.dot(along) * along).normalized()
    centre = (wrist + knuckles[0] + knuckles[1]) / 3 + 0.03 * along
    back = normal  # a camera looks along its −Z, so its Z points back at itself
    right = along.cross(back)
    rotation = Matrix((right, along, back)).transposed()
    return Matrix.Translation(centre + distance * normal) @ rotation.to_4x4()


def render(camera: bpy.types.Object, view: Matrix, path: Path) -> np.ndarray:
    camera.matrix_world = view
    scene = bpy.context.scene
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(str(path))
    pixels = np.array(image.pixels[:], dtype=np.float32).reshape(SIZE, SIZE, 4)
    bpy.data.images.remove(image)
    return pixels


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frame", type=int, default=41)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "retarget_rigify.png")
    args = parser.parse_args()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    target = generated_rigify()
    hand_bones = [bone.name for bone in target.data.bones if bone.name.endswith(".R")
                  and any(bone.name.startswith(f"DEF-{part}") for part in ("hand", "f_", "thumb"))]  # fmt: skip
    bone_boxes(target, hand_bones, "DEF-hand.R", ("DEF-f_index.01.R", "DEF-f_pinky.01.R"))
    truth = CaptureResult.load(asset_path(SAMPLE_TRUTH))
    source = build_hand_rig(scene.collection, default_hand_model(), truth.beta, "right")
    write_capture_action(source, truth, "sample")
    retarget_capture(source, target)
    source.location = (3.0, 0.0, 0.0)  # out of the other view
    scene.frame_set(args.frame)

    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(camera)
    camera.data.lens = 50
    scene.camera = camera
    scene.world = bpy.data.worlds.new("backdrop")
    scene.world.color = (0.9, 0.9, 0.88)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.view_settings.view_transform = "Standard"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "SINGLE"
    scene.display.shading.single_color = (0.8, 0.6, 0.48)
    scene.render.resolution_x = scene.render.resolution_y = SIZE
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    views = [
        render(camera, palm_view(source, "hand.R", "index.01.R", "little.01.R", 0.4), args.out),
        render(camera, palm_view(target, "DEF-hand.R", "DEF-f_index.01.R", "DEF-f_pinky.01.R", 0.36), args.out),
    ]
    joined = bpy.data.images.new("joined", 2 * SIZE, SIZE, alpha=True)
    joined.pixels.foreach_set(np.concatenate(views, axis=1).ravel())
    scene.render.image_settings.color_mode, scene.render.image_settings.compression = "RGB", 100
    joined.save_render(str(args.out), scene=scene)


if __name__ == "__main__":
    main()
