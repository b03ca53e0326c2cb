"""Render short held-out sequences of hands of known shape β, for choosing and measuring the shape fit's prior.

    .venv/bin/python -m benchmarks.render_shape_sequences --out /work/data/shape_eval [--count 6] [--frames 30]

Each sequence ``seq_NN`` is one hand of random β (``N(0, I)`` clipped to ±2) going through five of the sample's
gestures in a random order and turning about both image axes by random amounts, seen by a still camera of the
pipeline's 60° view: ``seq_NN.mp4`` and its ground truth ``seq_NN.npz`` (a ``CaptureResult`` whose ``beta`` is the
hand's shape). It is held out from DetNet's training as its test split is: a skin tone of the test split only
(``render_params.HELD_OUT_TONES``) over a test background (``backgrounds.TEST_BACKGROUNDS`` but the sample's
``coffee.png``). The scene is ``render_sample.stage_scene`` (Cycles on the CPU); a sequence already written is
skipped, so a stopped run resumes. ``benchmarks/shape_fit_eval.py`` captures them and scores the fit.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
from pathlib import Path

import cv2
import numpy as np

from addon.core import kinematics, rotations
from addon.core.capture_result import CaptureResult
from addon.core.hand_model import default_hand_model
from addon.inference.placement import camera_matrix, focal_from_fov
from training.data.backgrounds import TEST_BACKGROUNDS
from training.render.pose_sampler import GESTURES, PoseSampler, gesture_angles
from training.render.render_params import sample_tone, skin_colour
from training.render.render_sample import (
    GESTURE_ORDER,
    SAMPLE_LIGHTS,
    SIZE,
    Skin,
    composite,
    fit_background,
    stage_scene,
)

log = logging.getLogger("render_shape_sequences")

FPS = 30.0
BETA_LIMIT = 2.0
GESTURES_PER_SEQUENCE = 5
WRIST_CAMERA = np.array([0.0, 0.085, 0.45])
"""Wrist in the camera (metres, OpenCV axes): the sample's framing (``render_sample.WRIST_CAMERA``)."""
BACKGROUNDS = tuple(name for name in TEST_BACKGROUNDS if name != "coffee.png")


def sequence_truth(seed: int, frames: int) -> tuple[CaptureResult, Skin, str]:
    """Sequence ``seed``'s ground truth, skin and background file name (all drawn from ``seed``)."""
    rng = np.random.default_rng(seed)
    model = default_hand_model()
    beta = np.clip(rng.normal(size=model.num_betas), -BETA_LIMIT, BETA_LIMIT)
    order = rng.permutation(GESTURE_ORDER)[:GESTURES_PER_SEQUENCE]
    keys = np.stack([gesture_angles(GESTURES[name]) for name in order])
    position = np.linspace(0.0, len(keys) - 1, frames)
    index = np.minimum(position.astype(int), len(keys) - 2)
    ease = position - index
    ease = (ease * ease * (3.0 - 2.0 * ease))[:, None, None]
    local = PoseSampler(model).angles_to_local(keys[index] * (1.0 - ease) + keys[index + 1] * ease)
    local[:, 0] = _wrist_rotations(rng, frames)
    quat_global = rotations.canonical(kinematics.local_to_global(local))
    rest_joints = model.rest_joints(beta)
    joints = kinematics.forward_kinematics(quat_global, rest_joints, WRIST_CAMERA)
    projected = joints @ camera_matrix(SIZE, focal_from_fov(SIZE)).T
    truth = CaptureResult(
        joints_uv=projected[..., :2] / projected[..., 2:],
        joints_xyz=kinematics.normalize_joints(joints),
        quat_global=quat_global,
        beta=beta,
        confidence=np.ones(joints.shape[:2]),
        frame_index=np.arange(frames),
        fps=FPS,
        image_size=SIZE,
        hand="right",
        root_cam=np.broadcast_to(WRIST_CAMERA, (frames, 3)).copy(),
        source=f"seq_{seed:02d}.mp4",
    )
    skin = Skin(skin_colour(sample_tone(rng, "test"), rng.uniform(-0.06, 0.06, 3)), rng.uniform(0.3, 0.8), 0.2)
    return truth, skin, str(rng.choice(BACKGROUNDS))


def _wrist_rotations(rng: np.random.Generator, frames: int) -> np.ndarray:
    """``(frames, 4)``: palm to the camera, fingers up, turning about the image's vertical and horizontal axes."""
    facing = rotations.from_matrix(np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    time = np.linspace(0.0, 1.0, frames)
    turn_amplitude, tilt_amplitude = np.radians(rng.uniform(20.0, 60.0)), np.radians(rng.uniform(10.0, 30.0))
    phase = rng.uniform(0.0, 2.0 * np.pi)
    turn = turn_amplitude * np.sin(2.0 * np.pi * time + phase)[:, None] * np.array([0.0, 1.0, 0.0])
    tilt = tilt_amplitude * np.sin(4.0 * np.pi * time)[:, None] * np.array([1.0, 0.0, 0.0])
    swing = rotations.multiply(rotations.from_axis_angle(turn), rotations.from_axis_angle(tilt))
    return rotations.multiply(swing, facing)


def render_sequence(truth: CaptureResult, skin: Skin, background: np.ndarray, samples: int, video: Path) -> None:
    """Render ``truth``'s motion with Cycles and write it over ``background`` as ``video`` (mp4v), whole or not at
    all."""
    import bpy

    scene = stage_scene(truth, samples, size=SIZE, skin=skin, lights=SAMPLE_LIGHTS)
    partial = video.with_name(f".{video.name}")
    writer = cv2.VideoWriter(str(partial), cv2.VideoWriter_fourcc(*"mp4v"), FPS, SIZE)
    with tempfile.TemporaryDirectory() as folder:
        frame_path = Path(folder) / "frame.png"
        for frame in range(scene.frame_start, scene.frame_start + truth.num_frames):
            scene.frame_set(frame)
            scene.render.filepath = str(frame_path)
            bpy.ops.render.render(write_still=True)
            writer.write(composite(cv2.imread(str(frame_path), cv2.IMREAD_UNCHANGED), background))
    writer.release()
    partial.replace(video)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="folder for seq_NN.mp4 and seq_NN.npz")
    parser.add_argument("--backgrounds", type=Path, default=Path("/work/data/backgrounds"), help="the photos")
    parser.add_argument("--count", type=int, default=6, help="sequences (default 6)")
    parser.add_argument("--frames", type=int, default=30, help="frames per sequence (default 30)")
    parser.add_argument("--seed", type=int, default=100, help="seed of the first sequence (then +1 each)")
    parser.add_argument("--samples", type=int, default=16, help="Cycles samples per pixel")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
    args.out.mkdir(parents=True, exist_ok=True)
    for seed in range(args.seed, args.seed + args.count):
        video, label = args.out / f"seq_{seed:02d}.mp4", args.out / f"seq_{seed:02d}.npz"
        if video.exists() and label.exists():
            continue
        truth, skin, background = sequence_truth(seed, args.frames)
        render_sequence(truth, skin, fit_background(args.backgrounds / background), args.samples, video)
        truth.save(label)
        log.info("%s: β %s, skin %s, over %s", video.name, np.round(truth.beta, 2).tolist(), skin, background)


if __name__ == "__main__":
    main()
