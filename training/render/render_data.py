"""Render labelled hand images for DetNet: the bundled rig posed by the pose sampler, Cycles on the CPU.

    .venv/bin/python -m training.render.render_data --out renders --count 10000 --seed 0 [--size 128] [--samples 8] \
        [--split train|test] [--shard-size 64] [--threads 0]

Each image is a right hand (the rig of ``addon.blender.apply.apply_capture``) with a random pose and global
rotation from ``PoseSampler``, so the camera sees it from every side; the focal length spans a
``FOV_RANGE_DEG`` view and the hand's 1.3× joint box (a square of 1.3× the joints' larger pixel extent, as the
tracker crops) fills ``BOX_FILL`` of the shorter image side at a random place inside the frame, which sets the
distance. A forearm (``forearm_mesh``) leaves the wrist at a random bend. The skin's tone runs from very dark to
very light (``SKIN_TONES_SRGB``; the ``test`` split draws only ``HELD_OUT_TONES``, the ``train`` split never
does), its roughness and subsurface weight vary; one to three sun lamps of random direction, strength and tint
and one of Blender's studio-light HDRIs (``studio_lights``) light it. The film is transparent: RGBA PNGs to
composite over backgrounds later. Cycles renders ``--samples`` per pixel, denoised.

A shard is one Blender scene (``ShardScene``): the rig is built once at the shard's β and keyed with every
image's pose, one frame each, and the shard also shares the forearm's shape and the HDRI (changing a Cycles
world costs more than an image); the rest is set before each frame is rendered.

Deterministic from ``--seed``: image ``i``'s parameters come from ``np.random.default_rng((seed, i))`` and its
shard's from ``np.random.default_rng((seed, shard, SHARD_STREAM))``, so shards can be rendered in any order and a
stopped run resumes, skipping complete shards (``benchmarks/bench_render.py`` shows identical labels and
images for one seed, and the images per hour). Layout::

    DIR/manifest.json              settings, shard list, code versions, licences
    DIR/shard_00000/00000.png      image i = shard · shard_size + k as <k>.png (RGBA, 8 bit)
    DIR/shard_00000/labels.npz     written last (atomically): its presence marks the shard complete

``labels.npz``, ``n`` images, joints in ``skeleton.JOINT_NAMES`` order, float64 unless said:

- ``index`` ``(n,)`` int64: each image's global number ``i``;
- ``uv`` ``(n, 21, 2)``: joint pixels (u right, v down, pixel centres at integers) = projection of ``xyz``;
- ``xyz`` ``(n, 21, 3)``: joints in metres, OpenCV camera axes (x right, y down, z forward);
- ``visible`` ``(n, 21)`` bool: the joint is not hidden by another part of the hand (``joint_visibility``);
- ``beta`` ``(n, 10)``; ``quat_global`` ``(n, 21, 4)``: (w, x, y, z), hand-model rest frame → camera axes;
- ``intrinsics`` ``(n, 3, 3)``: ``K`` (``placement.camera_matrix``); ``tone`` ``(n,)``: skin tone, 0 dark … 1 light.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import bpy
import mathutils
import numpy as np

from addon.core import bone_space, kinematics, rotations
from addon.core.capture_result import CaptureResult
from addon.core.hand_model import default_hand_model
from addon.core.skeleton import ROOT_JOINT
from addon.inference.placement import camera_matrix, project

from .pose_sampler import PoseSampler
from .render_sample import Skin, Sun, stage_scene

log = logging.getLogger(__name__)

FOV_RANGE_DEG = (30.0, 75.0)
"""Field of view across the image, degrees: a tele lens to a wide phone camera."""
BOX_FILL = (0.45, 0.95)
"""Side of the 1.3× joint box as a fraction of the image's shorter side."""
NEAREST_JOINT_M = 0.08
"""No joint comes closer to the camera than this (metres)."""
SKIN_TONES_SRGB = np.array(
    [
        [0.16, 0.12, 0.10],
        [0.33, 0.22, 0.16],
        [0.55, 0.37, 0.26],
        [0.76, 0.58, 0.45],
        [0.91, 0.77, 0.66],
        [0.97, 0.89, 0.83],
    ]
)
"""Skin albedo anchors, sRGB, very dark (tone 0) to very light (tone 1), about the span of the Monk skin-tone
scale; a tone interpolates them in linear RGB, then each channel is jittered by ±6%."""
HELD_OUT_TONES = ((0.10, 0.15), (0.45, 0.50), (0.80, 0.85))
"""Bands of skin tone that only the test split (``--split test``) renders, so a held-out set has unseen tones."""
ROUGHNESS = (0.3, 0.8)
SUBSURFACE = (0.05, 0.4)
HDRI_STRENGTH = (0.2, 1.2)
"""Strength of the studio-light world, the light that reaches every side."""
MAX_SUNS = 3
FOREARM_NEAREST_M = 0.1
"""The forearm's far end stays at least this far in front of the camera."""
SHARD_STREAM = 1
"""Third seed word of the shard-level generator, so it never equals an image's ``(seed, index)`` stream."""
HIDDEN_TOLERANCE_M = 0.002
"""Surfaces within this distance in front of a joint do not count as occluding it."""
LICENCES = {
    "hand model": "assets/hand_model.npz: MakeHuman/MPFB2 assets via anny 0.6.2, CC0 1.0 (see assets/CREDITS.md)",
    "renders": "generated by this script with Blender's Cycles; no third-party textures; lit by the HDRIs below",
    "lighting": "Blender's bundled studio-light HDRIs (datafiles/studiolights/world), Poly Haven, CC0",
}


@dataclass(frozen=True)
class ShardParams:
    """What every image of a shard shares: ``beta`` ``(10,)`` (the rig is built once per shard), the forearm and
    the studio-light world (changing a Cycles world costs more than rendering the image).

    The forearm is a capped elliptic tube behind the wrist, ``forearm_length`` metres long, ``forearm_radii``
    (lateral, dorsal) metres at the wrist and ``forearm_flare`` times that at the far end. The world is
    ``studio_lights()[hdri]`` at ``hdri_strength``, turned by ``hdri_rotation`` radians about each world axis.
    """

    beta: np.ndarray
    forearm_length: float
    forearm_radii: tuple[float, float]
    forearm_flare: float
    hdri: int
    hdri_strength: float
    hdri_rotation: tuple[float, float, float]


@dataclass(frozen=True)
class ImageParams:
    """Everything else one image is rendered from: ``quat_global`` ``(21, 4)``, ``root_cam`` ``(3,)`` wrist
    position (metres, OpenCV camera axes), ``focal`` in pixels, the skin and its ``tone``, the suns and the
    forearm's ``forearm_bend`` ``(4,)``, its rotation at the wrist in the hand-model rest frame (wrist flexion
    and deviation)."""

    quat_global: np.ndarray
    root_cam: np.ndarray
    focal: float
    skin: Skin
    tone: float
    lights: tuple[Sun, ...]
    forearm_bend: np.ndarray


def skin_colour(tone: float, jitter: np.ndarray) -> tuple[float, float, float]:
    """Linear-RGB albedo of ``tone`` in [0, 1] along ``SKIN_TONES_SRGB``, times ``1 + jitter`` (``(3,)``)."""
    srgb = SKIN_TONES_SRGB
    linear = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)
    position = tone * (len(linear) - 1)
    low = min(int(position), len(linear) - 2)
    colour = linear[low] + (position - low) * (linear[low + 1] - linear[low])
    return tuple(float(c) for c in np.clip(colour * (1.0 + jitter), 0.0, 1.0))


def sun_rotation(direction_cam: np.ndarray) -> tuple[float, float, float]:
    """World Euler angles of a sun shining along ``direction_cam`` (``(3,)``, OpenCV camera axes): its local −Z."""
    world = bone_space.CAMERA_TO_BLENDER @ direction_cam
    return tuple(mathutils.Vector(-world).to_track_quat("Z", "Y").to_euler())


def random_suns(rng: np.random.Generator) -> tuple[Sun, ...]:
    """One to three suns; the first (key) comes from the camera's side of the hand, the others from anywhere."""
    suns = []
    for k in range(int(rng.integers(1, 4))):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        if k == 0:
            direction[2] = abs(direction[2]) + 0.3  # travels away from the camera: lights the visible side
            direction /= np.linalg.norm(direction)
        energy = rng.uniform(2.0, 6.0) if k == 0 else rng.uniform(0.5, 3.0)
        warmth = rng.uniform(-0.15, 0.15)  # warm (> 0) to cool (< 0) tint
        colour = (1.0 + warmth, 1.0, 1.0 - warmth)
        suns.append(Sun(f"sun{k}", float(energy), sun_rotation(direction), colour))
    return tuple(suns)


def joint_box(uv: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre ``(2,)`` and side (pixels) of the square 1.3× box of ``(21, 2)`` joint pixels."""
    low, high = uv.min(axis=0), uv.max(axis=0)
    return (low + high) / 2.0, 1.3 * float((high - low).max())


def place_hand(joints: np.ndarray, focal: float, size: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """The wrist position ``(3,)`` (metres, camera axes) that puts ``(21, 3)`` wrist-relative ``joints``' 1.3× box
    at a random ``BOX_FILL`` of the shorter side, inside the frame."""
    intrinsics = camera_matrix(size, focal)
    side = rng.uniform(*BOX_FILL) * min(size)
    centre = np.array([rng.uniform(side / 2, size[0] - side / 2), rng.uniform(side / 2, size[1] - side / 2)]) - 0.5
    middle = (joints.min(axis=0) + joints.max(axis=0)) / 2.0
    depth = focal * 1.3 * float((joints.max(axis=0) - joints.min(axis=0))[:2].max()) / side
    ray = np.array([(centre[0] - intrinsics[0, 2]) / focal, (centre[1] - intrinsics[1, 2]) / focal, 1.0])
    # Perspective spreads the joints nearer the camera: step back along the centre's ray until the box fits.
    for _ in range(100):
        root = ray * depth - middle
        box_centre, box_side = joint_box(project(joints + root, intrinsics))
        low, high = box_centre - box_side / 2, box_centre + box_side / 2
        in_frame = low.min() >= -0.5 and np.all(high <= np.array(size) - 0.5)
        if in_frame and (joints + root)[:, 2].min() >= NEAREST_JOINT_M:
            return root
        depth *= 1.05
    raise RuntimeError("could not fit the hand in the frame")  # unreachable for a hand-sized skeleton


def studio_lights() -> list[Path]:
    """Blender's bundled studio-light HDRIs (``datafiles/studiolights/world/*.exr``, CC0 from Poly Haven), sorted."""
    folder = Path(bpy.utils.system_resource("DATAFILES", path="studiolights/world"))
    lights = sorted(folder.glob("*.exr"))
    if not lights:
        raise SystemExit(f"{folder}: no studio-light .exr files in this Blender")
    return lights


def sample_shard(seed: int, shard: int, num_betas: int, num_hdris: int) -> ShardParams:
    """Shard ``shard``'s shared parameters, from ``np.random.default_rng((seed, shard, SHARD_STREAM))`` alone."""
    rng = np.random.default_rng((seed, shard, SHARD_STREAM))
    beta, length = rng.normal(size=num_betas), rng.uniform(0.2, 0.3)
    radii, flare = (rng.uniform(0.024, 0.032), rng.uniform(0.016, 0.022)), rng.uniform(1.1, 1.4)
    hdri, strength = int(rng.integers(num_hdris)), float(rng.uniform(*HDRI_STRENGTH))
    rotation = tuple(float(a) for a in rng.uniform(-np.pi, np.pi, 3))
    return ShardParams(beta, length, radii, flare, hdri, strength, rotation)


def sample_tone(rng: np.random.Generator, split: str) -> float:
    """A skin tone in [0, 1]: outside ``HELD_OUT_TONES`` for the ``"train"`` split, inside them for ``"test"``."""
    bands = np.array(HELD_OUT_TONES)
    widths = bands[:, 1] - bands[:, 0]
    if split == "test":
        band = rng.choice(len(bands), p=widths / widths.sum())
        return float(rng.uniform(*bands[band]))
    tone = rng.uniform(0.0, 1.0 - widths.sum())
    for low, width in zip(bands[:, 0], widths, strict=True):
        tone += width if tone >= low else 0.0
    return float(tone)


def sample_image(
    seed: int, index: int, size: tuple[int, int], sampler: PoseSampler, rest_joints: np.ndarray, split: str
) -> ImageParams:
    """Image ``index``'s parameters, from ``np.random.default_rng((seed, index))`` alone, for a hand whose rest
    joints are ``rest_joints`` ``(21, 3)`` (its shard's β); ``split`` picks the skin tones (``sample_tone``)."""
    rng = np.random.default_rng((seed, index))
    quat_global = sampler.sample(rng, 1).quat_global[0]
    joints = kinematics.forward_kinematics(quat_global, rest_joints)
    focal = 0.5 * max(size) / np.tan(np.radians(rng.uniform(*FOV_RANGE_DEG)) / 2.0)
    root = place_hand(joints, float(focal), size, rng)
    tone = sample_tone(rng, split)
    skin = Skin(skin_colour(tone, rng.uniform(-0.06, 0.06, 3)), rng.uniform(*ROUGHNESS), rng.uniform(*SUBSURFACE))
    lights = random_suns(rng)
    flexion, deviation = np.radians(rng.uniform(-60.0, 60.0)), np.radians(rng.uniform(-25.0, 25.0))
    bend = rotations.multiply(
        rotations.from_axis_angle(np.array([0.0, deviation, 0.0])),
        rotations.from_axis_angle(np.array([0.0, 0.0, flexion])),
    )
    return ImageParams(quat_global, root, float(focal), skin, tone, lights, bend)


def joint_visibility(scene: bpy.types.Scene, xyz: np.ndarray) -> np.ndarray:
    """``(21,)`` bool: each joint of ``(21, 3)`` camera-space ``xyz`` is seen, by ray casts against the evaluated mesh.

    A joint lies inside the mesh, so the ray from the camera crosses the skin of its own finger or palm once
    (none for a tip, which lies on the surface) and twice more for every other part in front of it. Counting
    crossings up to ``HIDDEN_TOLERANCE_M`` before the joint, ≤ 1 means visible; unlike a "first hit near the
    joint" test it needs no guess of how deep the joint sits, which differs between a finger and the palm.
    """
    depsgraph = bpy.context.evaluated_depsgraph_get()
    visible = np.zeros(len(xyz), dtype=bool)
    for joint, point in enumerate(xyz @ bone_space.CAMERA_TO_BLENDER.T):  # the camera is at the world origin
        distance = float(np.linalg.norm(point))
        direction = mathutils.Vector(point / distance)
        origin, travelled, crossings = mathutils.Vector((0.0, 0.0, 0.0)), 0.0, 0
        while crossings < 2:
            hit, location, *_ = scene.ray_cast(
                depsgraph, origin, direction, distance=distance - HIDDEN_TOLERANCE_M - travelled
            )
            if not hit:
                break
            crossings += 1
            travelled = location.length + 1e-5
            origin = location + direction * 1e-5
        visible[joint] = crossings <= 1
    return visible


def forearm_mesh(
    shard: ShardParams, rest_joints: np.ndarray, length: float, sides: int = 16
) -> tuple[np.ndarray, list[tuple[int, ...]]]:
    """Vertices ``(2 · sides + 2, 3)`` (hand-model rest frame, metres, relative to the wrist) and faces of a
    ``length`` metres forearm: an elliptic tube from 1 cm in front of the wrist (inside the palm) back along the
    wrist → middle-MCP line, ``shard``'s lateral radius across the palm and dorsal radius through it, flaring
    towards the elbow, capped at both ends."""
    forward = rest_joints[ROOT_JOINT] - rest_joints[0]
    forward /= np.linalg.norm(forward)
    dorsal = np.array([0.0, 1.0, 0.0]) - forward[1] * forward
    dorsal /= np.linalg.norm(dorsal)
    lateral = np.cross(forward, dorsal)
    angle = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)[:, None]
    ring = shard.forearm_radii[0] * np.cos(angle) * lateral + shard.forearm_radii[1] * np.sin(angle) * dorsal
    flare = 1.0 + (shard.forearm_flare - 1.0) * length / shard.forearm_length
    near, far = 0.01 * forward, -length * forward
    vertices = np.concatenate((near + ring, far + flare * ring, [near, far]))
    tube = [(k, (k + 1) % sides, sides + (k + 1) % sides, sides + k) for k in range(sides)]
    caps = [(2 * sides, (k + 1) % sides, k) for k in range(sides)]
    caps += [(2 * sides + 1, sides + k, sides + (k + 1) % sides) for k in range(sides)]
    return vertices, tube + caps


def forearm_length(shard: ShardParams, params: ImageParams, rest_joints: np.ndarray) -> float:
    """The shard's forearm length, shortened where the arm points at the camera so that its far end stays
    ``FOREARM_NEAREST_M`` in front of it (at least 3 cm of arm remain)."""
    forward = rest_joints[ROOT_JOINT] - rest_joints[0]
    turn = rotations.multiply(params.quat_global[0], rotations.conjugate(params.forearm_bend))
    towards_elbow = rotations.to_matrix(turn) @ (-forward / np.linalg.norm(forward))
    if towards_elbow[2] >= 0.0:
        return shard.forearm_length
    room = (params.root_cam[2] - FOREARM_NEAREST_M) / -towards_elbow[2]
    return float(np.clip(room, 0.03, shard.forearm_length))


class ShardScene:
    """One Blender scene for a whole shard: the rig at the shard's β keyed with every image's pose and wrist
    position (one frame per image), its camera, the forearm, skin, suns and a studio-light world; ``render``
    sets the rest of an image's parameters and renders its frame."""

    def __init__(
        self, shard: ShardParams, images: list[ImageParams], size: tuple[int, int], samples: int, threads: int
    ) -> None:
        model = default_hand_model()
        self.size, self.images, self.beta = size, images, shard.beta
        self.rest_joints = model.rest_joints(shard.beta)
        self.xyz = [kinematics.forward_kinematics(p.quat_global, self.rest_joints, p.root_cam) for p in images]
        self.intrinsics = [camera_matrix(size, p.focal) for p in images]
        result = CaptureResult(
            joints_uv=np.stack([project(x, k) for x, k in zip(self.xyz, self.intrinsics, strict=True)]),
            joints_xyz=kinematics.normalize_joints(np.stack(self.xyz)),
            quat_global=np.stack([p.quat_global for p in images]),
            beta=shard.beta,
            confidence=np.ones((len(images), len(self.rest_joints))),
            frame_index=np.arange(len(images)),
            fps=30.0,
            image_size=size,
            hand="right",
            root_cam=np.stack([p.root_cam for p in images]),
            source="render",
            focal=images[0].focal,
        )
        suns = tuple(Sun(f"sun{k}", 0.0, (0.0, 0.0, 0.0)) for k in range(MAX_SUNS))
        self.scene = stage_scene(result, samples, size, images[0].focal, images[0].skin, suns)
        self.scene.render.threads_mode = "FIXED" if threads else "AUTO"
        self.scene.render.threads = max(threads, 1)
        self.scene.cycles.use_denoising = True
        self.scene.cycles.denoising_prefilter = "FAST"
        self.scene.cycles.max_bounces = 4
        self.scene.render.use_persistent_data = True
        self.camera = self.scene.camera.data
        rig = self.scene.camera.parent
        self.shader = (
            next(c for c in rig.children if c.type == "MESH").data.materials[0].node_tree.nodes["Principled BSDF"]
        )
        self.suns = [self.scene.objects[sun.name] for sun in suns]
        self.shard = shard
        self.forearm = self._add_forearm(rig, shard)
        self._studio_world(shard)

    def _add_forearm(self, rig: bpy.types.Object, shard: ShardParams) -> bpy.types.Object:
        vertices, faces = forearm_mesh(shard, self.rest_joints, shard.forearm_length)
        mesh = bpy.data.meshes.new("forearm")
        mesh.from_pydata(vertices.tolist(), [], faces)
        mesh.shade_smooth()
        mesh.materials.append(bpy.data.materials["skin"])
        forearm = bpy.data.objects.new("forearm", mesh)
        self.scene.collection.objects.link(forearm)
        forearm.parent = rig
        return forearm

    def _studio_world(self, shard: ShardParams) -> None:
        world = self.scene.world
        world.use_nodes = True
        nodes, links = world.node_tree.nodes, world.node_tree.links
        environment = nodes.new("ShaderNodeTexEnvironment")
        mapping = nodes.new("ShaderNodeMapping")
        coordinates = nodes.new("ShaderNodeTexCoord")
        links.new(coordinates.outputs["Generated"], mapping.inputs["Vector"])
        links.new(mapping.outputs["Vector"], environment.inputs["Vector"])
        background = nodes["Background"]
        links.new(environment.outputs["Color"], background.inputs["Color"])
        environment.image = bpy.data.images.load(str(studio_lights()[shard.hdri]))
        mapping.inputs["Rotation"].default_value = shard.hdri_rotation
        background.inputs["Strength"].default_value = shard.hdri_strength

    def render(self, k: int, path: Path) -> dict[str, np.ndarray]:
        """Render image ``k`` of the shard to ``path`` (RGBA PNG); its labels (module docstring)."""
        params, scene = self.images[k], self.scene
        scene.frame_set(scene.frame_start + k)
        self.camera.angle = 2.0 * np.arctan(0.5 * max(self.size) / params.focal)
        self.shader.inputs["Base Color"].default_value = (*params.skin.colour, 1.0)
        self.shader.inputs["Roughness"].default_value = params.skin.roughness
        self.shader.inputs["Subsurface Weight"].default_value = params.skin.subsurface
        for light, sun in zip(self.suns, (*params.lights, *[None] * MAX_SUNS), strict=False):
            light.data.energy = 0.0 if sun is None else sun.energy
            if sun is not None:
                light.data.color, light.rotation_euler = sun.colour, sun.rotation
        self._pose_forearm(params)
        xyz = self.xyz[k]
        visible = joint_visibility(scene, xyz)
        scene.render.filepath = str(path)
        bpy.ops.render.render(write_still=True)
        return {
            "uv": project(xyz, self.intrinsics[k]),
            "xyz": xyz,
            "visible": visible,
            "beta": self.beta,
            "quat_global": params.quat_global,
            "intrinsics": self.intrinsics[k],
            "tone": np.float64(params.tone),
        }

    def _pose_forearm(self, params: ImageParams) -> None:
        """Move the forearm's vertices to the wrist, turned by the hand's global rotation and then the wrist bend,
        in the rig's (armature) space: the camera frame in OpenGL axes."""
        length = forearm_length(self.shard, params, self.rest_joints)
        vertices, _ = forearm_mesh(self.shard, self.rest_joints, length)
        turn = rotations.to_matrix(rotations.multiply(params.quat_global[0], rotations.conjugate(params.forearm_bend)))
        camera = vertices @ turn.T + params.root_cam
        mesh = self.forearm.data
        mesh.vertices.foreach_set("co", (camera @ bone_space.ARMATURE_FROM_CAMERA.T).astype(np.float32).ravel())
        mesh.update()


def shard_indices(shard: int, shard_size: int, count: int) -> np.ndarray:
    """Global image numbers of ``shard``."""
    return np.arange(shard * shard_size, min((shard + 1) * shard_size, count))


def shard_complete(folder: Path, indices: np.ndarray) -> bool:
    """Whether ``folder`` holds every image of ``indices`` and a readable ``labels.npz`` listing them."""
    try:
        with np.load(folder / "labels.npz") as labels:
            listed = labels["index"]
    except (OSError, KeyError, ValueError):
        return False
    pngs = all((folder / f"{k:05d}.png").is_file() for k in range(len(indices)))
    return pngs and np.array_equal(listed, indices)


def render_shard(
    folder: Path,
    shard: int,
    indices: np.ndarray,
    seed: int,
    size: tuple[int, int],
    split: str,
    samples: int,
    threads: int,
) -> None:
    """Render ``indices`` into ``folder`` as ``<k>.png`` and then ``labels.npz`` (atomically, last)."""
    folder.mkdir(parents=True, exist_ok=True)
    model = default_hand_model()
    shard_params = sample_shard(seed, shard, model.num_betas, len(studio_lights()))
    rest_joints, sampler = model.rest_joints(shard_params.beta), PoseSampler(model)
    images = [sample_image(seed, int(i), size, sampler, rest_joints, split) for i in indices]
    scene = ShardScene(shard_params, images, size, samples, threads)
    per_image = [scene.render(k, folder / f"{k:05d}.png") for k in range(len(indices))]
    arrays = {name: np.stack([labels[name] for labels in per_image]) for name in per_image[0]}
    handle, temporary = tempfile.mkstemp(dir=folder, prefix=".labels.", suffix=".npz.tmp")
    try:
        with os.fdopen(handle, "wb") as file:
            np.savez_compressed(file, index=indices.astype(np.int64), **arrays)
        os.replace(temporary, folder / "labels.npz")
    finally:
        Path(temporary).unlink(missing_ok=True)


def code_version() -> str | None:
    """``git rev-parse HEAD`` of the checkout this file is in, or ``None`` outside a git checkout."""
    try:
        run = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True, check=True
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return run.stdout.strip()


def write_manifest(out: Path, settings: dict[str, int | str], shards: list[dict[str, object]]) -> None:
    """Write ``manifest.json``; a resumed run must have the same settings, and adds its code version to the list."""
    path = out / "manifest.json"
    versions: list[str | None] = []
    if path.is_file():
        try:
            previous = json.loads(path.read_text())
            versions = list(previous["code_versions"])
        except (ValueError, TypeError, KeyError) as error:
            raise SystemExit(f"{path}: not a render manifest ({error}); use another --out") from None
        for name, value in settings.items():
            if previous.get(name) != value:
                raise SystemExit(
                    f"{path}: made with {name} {previous.get(name)!r}, not {value!r}; use another --out or the same"
                )
    version = code_version()
    if version not in versions:
        versions.append(version)
    manifest = {**settings, "shards": shards, "code_versions": versions, "licences": LICENCES}
    path.write_text(json.dumps(manifest, indent=2) + "\n")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="dataset folder (created; resumed if it exists)")
    parser.add_argument("--count", type=int, required=True, help="number of images")
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--size", type=int, default=128, help="square image side, pixels")
    parser.add_argument("--samples", type=int, default=8, help="Cycles samples per pixel (denoised)")
    parser.add_argument("--split", choices=("train", "test"), default="train", help="skin tones (HELD_OUT_TONES)")
    parser.add_argument("--shard-size", type=int, default=64, help="images per shard folder (one β and forearm each)")
    parser.add_argument("--threads", type=int, default=0, help="Cycles threads (0: all cores)")
    args = parser.parse_args(argv)
    for name in ("count", "size", "samples", "shard_size"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1 (got {getattr(args, name)})")
    if args.seed < 0 or args.threads < 0:
        parser.error(f"--seed and --threads must be 0 or more (got {args.seed}, {args.threads})")
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"{args.out}: is a file; --out names the dataset folder")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
    size = (args.size, args.size)
    settings = {"seed": args.seed, "count": args.count, "size": args.size, "samples": args.samples, "split": args.split}
    settings["shard_size"] = args.shard_size
    shards = [
        {"name": f"shard_{s:05d}", "first": int(i[0]), "count": len(i)}
        for s in range(-(-args.count // args.shard_size))
        if len(i := shard_indices(s, args.shard_size, args.count))
    ]
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        parser.error(f"{args.out}: cannot be created ({error.strerror or error})")
    write_manifest(args.out, settings, shards)
    rendered, start = 0, time.perf_counter()
    for number, shard in enumerate(shards):
        folder, indices = args.out / str(shard["name"]), shard_indices(number, args.shard_size, args.count)
        if shard_complete(folder, indices):
            log.info("%s: complete, skipped", folder)
            continue
        render_shard(folder, number, indices, args.seed, size, args.split, args.samples, args.threads)
        rendered += len(indices)
        hours = (time.perf_counter() - start) / 3600.0
        log.info("%s: %d images (%.0f images per hour so far)", folder, len(indices), rendered / max(hours, 1e-9))
    hours = (time.perf_counter() - start) / 3600.0
    log.info("rendered %d images in %.1f s: %.0f images per hour", rendered, hours * 3600, rendered / max(hours, 1e-9))


if __name__ == "__main__":
    main()
