"""Render the bundled sample footage: the open hand moving through gestures and turning, over a photo.

    .venv/bin/python -m training.render.render_sample --background coffee.png --out assets/samples
    .venv/bin/python -m training.render.render_sample --background coffee.png --out assets/samples --two-hands

Writes ``hand.mp4`` (3 s, 30 fps, 400×300, H.264-free ``mp4v``) and ``hand_truth.npz``: the ground
truth as a ``CaptureResult`` (joints in pixels and in DetNet's frame, global rotations, β = 0,
``root_cam``), so a capture of the clip can be compared with it. The hand is the bundled rig
(``addon.blender.apply.apply_capture`` with root motion and the capture camera), skinned, rendered by
Cycles on the CPU with a transparent film and composited over the still background photo; the camera
is still. Deterministic: the poses come from the pose sampler's named gestures.

``--two-hands`` writes the two-hand sample instead, ``hands.mp4`` (3.5 s) and ``hands_truth.npz`` (a two-hand
``Take``): both hands crossing once and the left one leaving the frame for a while (``two_hand_sample``), their two
rigs keyed by ``apply.apply_take`` under the same lights, skin and photo.

The background used for the shipped clip is scikit-image's ``coffee.png`` (CC0, photograph by Rachel
Michetti), read from the scikit-image wheel; see ``assets/CREDITS.md``.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
from dataclasses import dataclass
from pathlib import Path

import bpy
import cv2
import numpy as np

from addon.blender.apply import apply_take
from addon.core import kinematics, rotations
from addon.core.capture_result import CaptureResult
from addon.core.hand_model import default_hand_model
from addon.core.take import Take
from addon.inference.placement import camera_matrix, focal_from_fov

from . import two_hand_sample
from .pose_sampler import GESTURES, PoseSampler, gesture_angles

log = logging.getLogger(__name__)

SIZE = (400, 300)
FPS = 30.0
SECONDS = 3.0
GESTURE_ORDER = ("relaxed", "fist", "point", "victory", "ok", "spread", "thumbs_up")
WRIST_CAMERA = np.array([0.0, 0.085, 0.45])
"""Wrist position in the camera (metres, OpenCV axes): below the centre, so the upright hand fills the frame."""


def gesture_track(frames: int) -> np.ndarray:
    """``(frames, 15, 3)`` joint angles easing from each gesture of ``GESTURE_ORDER`` to the next."""
    keys = np.stack([gesture_angles(GESTURES[name]) for name in GESTURE_ORDER])
    position = np.linspace(0.0, len(keys) - 1, frames)
    index = np.minimum(position.astype(int), len(keys) - 2)
    ease = position - index
    ease = ease * ease * (3.0 - 2.0 * ease)
    return keys[index] * (1.0 - ease[:, None, None]) + keys[index + 1] * ease[:, None, None]


def wrist_rotations(frames: int) -> np.ndarray:
    """``(frames, 4)`` global hand rotations: palm to the camera, fingers up, turning about both image axes."""
    # Hand frame → camera: fingers (+x) up the image (−y), back of the hand (+y) away (+z), +z → −x.
    facing = rotations.from_matrix(np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    time = np.linspace(0.0, 1.0, frames)
    turn = np.radians(55.0) * np.sin(2.0 * np.pi * time)[:, None] * np.array([0.0, 1.0, 0.0])
    tilt = np.radians(20.0) * np.sin(4.0 * np.pi * time)[:, None] * np.array([1.0, 0.0, 0.0])
    swing = rotations.multiply(rotations.from_axis_angle(turn), rotations.from_axis_angle(tilt))
    return rotations.multiply(swing, facing)


def ground_truth() -> CaptureResult:
    """The sample's motion as a ``CaptureResult`` (projected with the pipeline's default 60° camera)."""
    model = default_hand_model()
    frames = round(SECONDS * FPS)
    local = PoseSampler(model).angles_to_local(gesture_track(frames))
    local[:, 0] = wrist_rotations(frames)
    quat_global = rotations.canonical(kinematics.local_to_global(local))
    joints = kinematics.forward_kinematics(quat_global, model.joint_template, WRIST_CAMERA)
    intrinsics = camera_matrix(SIZE, focal_from_fov(SIZE))
    projected = joints @ intrinsics.T
    return CaptureResult(
        joints_uv=projected[..., :2] / projected[..., 2:],
        joints_xyz=kinematics.normalize_joints(joints),
        quat_global=quat_global,
        beta=np.zeros(model.num_betas),
        confidence=np.ones(joints.shape[:2]),
        frame_index=np.arange(frames),
        fps=FPS,
        image_size=SIZE,
        hand="right",
        root_cam=np.broadcast_to(WRIST_CAMERA, (frames, 3)).copy(),
        source="hand.mp4",
    )


@dataclass(frozen=True)
class Skin:
    """The hand's Principled BSDF: ``colour`` linear RGB, ``roughness`` and ``subsurface`` weight, all in [0, 1]."""

    colour: tuple[float, float, float] = (0.56, 0.27, 0.15)
    roughness: float = 0.5
    subsurface: float = 0.2


@dataclass(frozen=True)
class Sun:
    """A sun lamp: ``energy`` W/m², ``rotation`` XYZ Euler radians in Blender's world, ``colour`` linear RGB."""

    name: str
    energy: float
    rotation: tuple[float, float, float]
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)


SAMPLE_SKIN = Skin()
SAMPLE_LIGHTS: tuple[Sun, ...] = (Sun("key", 4.0, (0.6, 0.3, 0.4)), Sun("fill", 1.5, (-0.5, -0.6, -0.8)))


def stage_scene(
    result: CaptureResult | Take,
    samples: int,
    size: tuple[int, int] = SIZE,
    focal: float | None = None,
    skin: Skin = SAMPLE_SKIN,
    lights: tuple[Sun, ...] = SAMPLE_LIGHTS,
    ambient: float = 0.35,
) -> bpy.types.Scene:
    """An empty scene with the keyed rig (a rig per hand of a ``Take``), the capture camera, skin, lights and Cycles
    at ``samples``.

    ``size`` is the render's (width, height) in pixels, ``focal`` the camera's focal length in pixels (the
    pipeline's 60° view of ``size`` by default), ``ambient`` the grey world colour.
    """
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    take = result if isinstance(result, Take) else Take((result,))
    rigs = apply_take(scene, take, root_motion=True, focal=focal or focal_from_fov(size))
    material = bpy.data.materials.new("skin")
    material.use_nodes = True
    shader = material.node_tree.nodes["Principled BSDF"]
    shader.inputs["Base Color"].default_value = (*skin.colour, 1.0)
    shader.inputs["Roughness"].default_value = skin.roughness
    shader.inputs["Subsurface Weight"].default_value = skin.subsurface
    shader.inputs["Subsurface Scale"].default_value = 0.004  # metres: skin scatters a few millimetres
    for child in (child for rig in rigs for child in rig.children):
        if child.type == "MESH":
            child.data.materials.append(material)
    for sun in lights:
        light = bpy.data.objects.new(sun.name, bpy.data.lights.new(sun.name, "SUN"))
        light.data.energy = sun.energy
        light.data.color = sun.colour
        light.rotation_euler = sun.rotation
        scene.collection.objects.link(light)
    world = bpy.data.worlds.new("world")
    world.color = (ambient, ambient, ambient)
    scene.world = world
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.render.film_transparent = True
    scene.view_settings.view_transform = "Standard"  # the photo is sRGB: keep the skin's colour as it is
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    return scene


def composite(rgba: np.ndarray, background: np.ndarray) -> np.ndarray:
    """``(H, W, 4)`` uint8 render over an ``(H, W, 3)`` uint8 BGR background → BGR uint8."""
    alpha = rgba[..., 3:].astype(np.float32) / 255.0
    return (rgba[..., :3].astype(np.float32) * alpha + background.astype(np.float32) * (1.0 - alpha)).astype(np.uint8)


def fit_background(path: Path) -> np.ndarray:
    """The photo scaled to cover ``SIZE`` and centre-cropped, BGR uint8."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise SystemExit(f"{path}: not a readable image")
    width, height = SIZE
    scale = max(width / image.shape[1], height / image.shape[0])
    image = cv2.resize(image, (round(image.shape[1] * scale), round(image.shape[0] * scale)), cv2.INTER_AREA)
    top, left = (image.shape[0] - height) // 2, (image.shape[1] - width) // 2
    return image[top : top + height, left : left + width]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--background", type=Path, required=True, help="a photo (scaled and cropped to 400×300)")
    parser.add_argument("--out", type=Path, default=Path("assets/samples"))
    parser.add_argument("--samples", type=int, default=16, help="Cycles samples per pixel")
    parser.add_argument("--two-hands", action="store_true", help="the two-hand sample (hands.mp4, hands_truth.npz)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
    background = fit_background(args.background)
    truth = two_hand_sample.ground_truth() if args.two_hands else Take((ground_truth(),))
    stem = Path(truth.source).stem
    scene = stage_scene(truth, args.samples)
    args.out.mkdir(parents=True, exist_ok=True)
    video, truth_path = args.out / f"{stem}.mp4", args.out / f"{stem}_truth.npz"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), FPS, SIZE)
    with tempfile.TemporaryDirectory() as folder:
        frame_path = Path(folder) / "frame.png"
        for frame in range(scene.frame_start, scene.frame_start + truth.num_frames):
            scene.frame_set(frame)
            scene.render.filepath = str(frame_path)
            bpy.ops.render.render(write_still=True)
            writer.write(composite(cv2.imread(str(frame_path), cv2.IMREAD_UNCHANGED), background))
            log.info("frame %d of %d", frame - scene.frame_start + 1, truth.num_frames)
    writer.release()
    truth.save(truth_path)
    log.info("wrote %s and %s (%d frames)", video, truth_path, truth.num_frames)


if __name__ == "__main__":
    main()
