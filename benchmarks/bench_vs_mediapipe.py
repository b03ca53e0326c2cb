"""handmocap's capture at its default settings beside MediaPipe Hands, on the same frames in the same run.

    .venv/bin/python benchmarks/bench_vs_mediapipe.py [--mediapipe-python VENV/bin/python] [--repeats 3] \
        [--crop-views N] [--precision int8|fp32] [--detnet FILE] [--memory] [--held-out DIR]

Two clips: the bundled sample (400 × 300, 90 frames, with its ground truth) and the same frames at 720p (scaled
3.2× to 1280 × 960 and the middle 1280 × 720 kept: the scene as a 720p camera would film it, the hand 3.2× as many
pixels across), written with OpenCV into a temporary folder. Each clip is read by

- ``handmocap capture`` at its default settings (``run_capture`` with a fresh ``CaptureSettings``: its default
  crop views, DetNet precision, tracker and palm detector, unless ``--crop-views``, ``--precision`` or ``--detnet``
  say others;
  models loaded and warmed up before the clock starts; decoding, detection, DetNet, shape, IKNet, filters and
  placement timed), and
- MediaPipe Hands 0.10.21 in tracking mode with the full models (``benchmarks/mediapipe_peer.py video``, in the
  venv ``scripts/mediapipe_venv.sh`` makes; decoding included, model loading not),

alternately ``--repeats`` times, the best run of each counted (these machines are noisy: the ratio in one run is
the figure, absolute fps mean little). Printed: frames per second of each, their ratio, and the 2D error of each
against the sample's ground truth (mean px, PCK@0.1 of 1.3 × the joint box) over the frames it found a hand in,
and how many those were; and the peak memory of a capture of 1 and of 15 minutes of 640 × 480 (a looped clip,
``--memory``), each in its own process.

``--held-out DIR`` also captures, untimed, with the same settings, each rendered sequence ``seq_*.mp4`` of ``DIR``
beside its truth ``seq_*.npz`` (``benchmarks/render_shape_sequences.py``: hands of shapes, skin tones and
backgrounds DetNet's training never saw) and prints the error over all their frames (a capture gives every frame a
pose, holding one where it found no hand), and how many frames it found a hand in: the settings' accuracy on far
more frames than the sample's 90 of one hand.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from addon.core.assets import DETNET_PRECISIONS, SAMPLE_CLIP, SAMPLE_TRUTH, asset_path
from addon.core.capture_result import CaptureResult
from addon.inference.crop_views import CROP_VIEW_COUNTS
from addon.inference.frame_source import open_frame_source
from addon.inference.pipeline import CaptureModels, CaptureSettings, run_capture

PEER = Path(__file__).resolve().parent / "mediapipe_peer.py"
SCALE_720P = 3.2
ROWS_CUT_720P = 120
"""The 720p clip: the sample's 400 × 300 frames scaled by this to 1280 × 960, this many rows cut at the top and at
the bottom."""


def write_clip(path: Path, frames: list[np.ndarray], fps: float) -> Path:
    """RGB frames → an mp4 (mp4v) at ``path``."""
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def at_720p(frame: np.ndarray) -> np.ndarray:
    """A 400 × 300 frame as the 1280 × 720 frame of the same scene (``SCALE_720P``, ``ROWS_CUT_720P``)."""
    height, width = frame.shape[:2]
    scaled = cv2.resize(frame, (round(width * SCALE_720P), round(height * SCALE_720P)), interpolation=cv2.INTER_CUBIC)
    return scaled[ROWS_CUT_720P : scaled.shape[0] - ROWS_CUT_720P]


def uv_at_720p(uv: np.ndarray) -> np.ndarray:
    """``(..., 2)`` pixels of the sample (centres at integers) → the same points' pixels in ``at_720p``'s frames."""
    return (np.asarray(uv) + 0.5) * SCALE_720P - 0.5 - np.array([0.0, ROWS_CUT_720P])


def clips(folder: Path) -> list[tuple[str, Path, np.ndarray]]:
    """The two clips and each one's true ``(T, 21, 2)`` joints in its own pixels."""
    source = open_frame_source(asset_path(SAMPLE_CLIP))
    frames = [frame.image for frame in source.frames()]
    truth = CaptureResult.load(asset_path(SAMPLE_TRUTH)).joints_uv
    wide = write_clip(folder / "sample_720p.mp4", [at_720p(frame) for frame in frames], source.fps)
    return [("sample 400x300", asset_path(SAMPLE_CLIP), truth), ("720p", wide, uv_at_720p(truth))]


def errors(found: np.ndarray, present: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Mean px and PCK@0.1 (of 1.3 × the true joint box) over the frames where ``present``."""
    box = 1.3 * np.max(truth.max(axis=1) - truth.min(axis=1), axis=1)
    distance = np.linalg.norm(found - truth, axis=-1)[present]
    return {
        "frames_with_hand": int(present.sum()),
        "mean_px": float(distance.mean()) if distance.size else float("nan"),
        "pck@0.1": float(np.mean(distance <= 0.1 * box[present, None])) if distance.size else 0.0,
    }


def time_handmocap(video: Path, **options: object) -> tuple[float, np.ndarray, np.ndarray]:
    """Seconds of one capture of ``video`` (default settings, but for ``options``), its ``(T, 21, 2)`` joints and
    which frames had a hand."""
    settings = CaptureSettings(input=video, **options)
    models = CaptureModels.load(settings)
    size = models.detnet.crop_size
    models.detnet(np.zeros((1, size, size, 3), np.uint8))
    if models.detector is not None:
        models.detector(np.zeros((size, size, 3), np.uint8))
    started = time.perf_counter()
    result = run_capture(settings, models=models, report=lambda level, message: None)
    seconds = time.perf_counter() - started
    return seconds, result.joints_uv, settings.tracker.found_hand(result.confidence)


def time_mediapipe(video: Path, python: Path) -> tuple[float, np.ndarray, np.ndarray]:
    """Seconds of MediaPipe's tracking over ``video`` (its own timing), its joints and which frames had a hand."""
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "mediapipe.json"
        subprocess.run([str(python), str(PEER), "video", str(video), str(out)], check=True, capture_output=True)
        result = json.loads(out.read_text())
    present = np.array([uv is not None for uv in result["uv"]])
    uv = np.array([uv if uv is not None else np.zeros((21, 2)) for uv in result["uv"]])
    return result["seconds"], uv, present


def held_out_errors(folder: Path, **options: object) -> dict[str, float]:
    """Mean px and PCK@0.1 over every frame of the sequences in ``folder`` (``--held-out``), captured with the
    default settings but for ``options``, and the frames found a hand in."""
    found, truths, present = [], [], []
    for truth_file in sorted(folder.glob("seq_*.npz")):
        _, uv, has_hand = time_handmocap(truth_file.with_suffix(".mp4"), **options)
        found.append(uv)
        truths.append(CaptureResult.load(truth_file).joints_uv)
        present.append(has_hand)
    if not found:
        raise SystemExit(f"{folder}: no seq_*.npz with its seq_*.mp4")
    every = errors(np.concatenate(found), np.ones(sum(map(len, found)), bool), np.concatenate(truths))
    return {**every, "sequences": len(found), "frames_with_hand": int(np.concatenate(present).sum())}


def peak_memory_mb(minutes: float, folder: Path) -> float:
    """Peak resident memory (MB) of a capture of ``minutes`` of 640 × 480 footage, in a process of its own."""
    frames = [cv2.resize(frame.image, (640, 480)) for frame in open_frame_source(asset_path(SAMPLE_CLIP)).frames()]
    loop = frames + frames[::-1]
    count = int(minutes * 60 * 30)
    path = folder / f"long_{minutes:g}min.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (640, 480))
    for k in range(count):
        writer.write(cv2.cvtColor(loop[k % len(loop)], cv2.COLOR_RGB2BGR))
    writer.release()
    # The child's own high-water mark (VmHWM, kB): its ru_maxrss would keep this process's peak across the exec.
    code = (
        "import re, sys; from pathlib import Path; from addon.inference.pipeline import CaptureSettings, "
        "run_capture; run_capture(CaptureSettings(input=Path(sys.argv[1])), report=lambda l, m: None); "
        "print(re.search(r'VmHWM:\\s+(\\d+)', Path('/proc/self/status').read_text()).group(1))"
    )
    completed = subprocess.run([sys.executable, "-c", code, str(path)], check=True, capture_output=True, text=True)
    return int(completed.stdout.split()[-1]) / 1024.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mediapipe-python", type=Path, help="python of a venv with mediapipe==0.10.21")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--memory", action="store_true", help="also the peak memory of 1 and 15 minutes")
    parser.add_argument("--crop-views", type=int, choices=CROP_VIEW_COUNTS, help="instead of the default views")
    parser.add_argument("--precision", choices=tuple(DETNET_PRECISIONS), help="instead of the default DetNet")
    parser.add_argument("--detnet", type=Path, help="a DetNet .onnx instead of the bundled one")
    parser.add_argument("--held-out", type=Path, help="also the error on the rendered sequences in this folder")
    args = parser.parse_args()
    names = ("crop_views", "precision", "detnet")
    options = {name: getattr(args, name) for name in names if getattr(args, name) is not None}
    with tempfile.TemporaryDirectory() as folder:
        for name, video, truth in clips(Path(folder)):
            ours, theirs = [], []
            for _ in range(args.repeats):
                ours.append(time_handmocap(video, **options))
                if args.mediapipe_python:
                    theirs.append(time_mediapipe(video, args.mediapipe_python))
            frames = len(truth)
            best = min(ours, key=lambda run: run[0])
            line = f"{name}: handmocap{options or ''} {frames / best[0]:.1f} fps {errors(best[1], best[2], truth)}"
            if theirs:
                peer = min(theirs, key=lambda run: run[0])
                line += f"; MediaPipe {frames / peer[0]:.1f} fps {errors(peer[1], peer[2], truth)}"
                line += f"; ratio {peer[0] / best[0]:.2f}"
            print(line, flush=True)
        if args.held_out:
            print(f"held-out sequences: handmocap{options or ''} {held_out_errors(args.held_out, **options)}")
        if args.memory:
            one, fifteen = peak_memory_mb(1, Path(folder)), peak_memory_mb(15, Path(folder))
            print(f"peak memory: 1 min {one:.0f} MB, 15 min {fifteen:.0f} MB ({fifteen / one - 1:+.1%})")


if __name__ == "__main__":
    main()
