"""What each rendered image and shard is drawn from: seeded parameters, and the geometry that follows from them.

An image (``sample_image``, from ``np.random.default_rng((seed, index))`` alone) is a right hand with a random pose
and global rotation from ``PoseSampler``, so the camera sees it from every side; the focal length spans a
``FOV_RANGE_DEG`` view and the hand's 1.3× joint box (a square of 1.3× the joints' larger pixel extent, as the
tracker crops) fills ``BOX_FILL`` of the shorter image side at a random place inside the frame, which sets the
distance (``place_hand``). A forearm leaves the wrist at a random bend. The skin's tone runs from very dark to very
light (``SKIN_TONES_SRGB``; the ``test`` split draws only ``HELD_OUT_TONES``, the ``train`` split never does), its
roughness and subsurface weight vary; one to ``MAX_SUNS`` sun lamps of random direction, strength and tint light it.

A shard (``sample_shard``, from ``np.random.default_rng((seed, shard, SHARD_STREAM))``) shares the hand's β, the
forearm's shape (``forearm_mesh``, shortened per image by ``forearm_length`` where it points at the camera) and one
of Blender's studio-light HDRIs with its strength and turn. ``render_data`` builds and renders the scene from them.
"""

from __future__ import annotations

from dataclasses import dataclass

import bpy  # noqa: F401  (the bpy wheel's mathutils can be imported only once bpy is)
import mathutils
import numpy as np

from addon.core import bone_space, kinematics, rotations
from addon.core.skeleton import ROOT_JOINT
from addon.inference.placement import camera_matrix, project

from .pose_sampler import PoseSampler
from .render_sample import Skin, Sun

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
