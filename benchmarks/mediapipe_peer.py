"""MediaPipe Hands as the peer of evaluations and benchmarks: run inside its own venv, never by the product.

    /path/to/mediapipe-venv/bin/python benchmarks/mediapipe_peer.py images LIST.json OUT.json [--max-hands 2]
    /path/to/mediapipe-venv/bin/python benchmarks/mediapipe_peer.py video VIDEO OUT.json [--max-hands 1]

``images``: ``LIST.json`` is a JSON list of image paths. Each image goes through MediaPipe Hands
(``mediapipe.solutions.hands``, static-image mode: the palm detector on every image, then the landmark network on
each palm's crop; ``model_complexity=1``, the full models; detection confidence 0.5). ``OUT.json`` gets, per image
in order, the hands found: 21 landmarks in image pixels (x right, y down; joint order of DESIGN.md, which is
MediaPipe's) and the handedness MediaPipe reports with its score ("Left"/"Right" as MediaPipe names them, for a
mirrored selfie image).

``video``: every frame of ``VIDEO`` through MediaPipe Hands in its tracking mode (the palm detector only until a
hand is found or lost; the full models), timed from the first decode to the last result (decoding included, model
loading not). ``OUT.json`` gets ``seconds``, ``frames`` and per frame the first hand's landmarks (or null).

This file imports only mediapipe, OpenCV and numpy (the venv ``scripts/mediapipe_venv.sh`` makes has them).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def detect_images(paths: list[str], max_hands: int) -> list[list[dict]]:
    """MediaPipe's hands in each image (module docstring)."""
    import cv2
    import mediapipe as mp

    results = []
    with mp.solutions.hands.Hands(
        static_image_mode=True, max_num_hands=max_hands, model_complexity=1, min_detection_confidence=0.5
    ) as hands:
        for path in paths:
            image = cv2.imread(path, cv2.IMREAD_COLOR)
            if image is None:
                raise SystemExit(f"{path}: not a readable image")
            height, width = image.shape[:2]
            found = hands.process(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
            image_hands = []
            for landmarks, handedness in zip(
                found.multi_hand_landmarks or [], found.multi_handedness or [], strict=True
            ):
                label = handedness.classification[0]
                points = [[point.x * width, point.y * height] for point in landmarks.landmark]
                image_hands.append({"uv": points, "handedness": label.label, "score": label.score})
            results.append(image_hands)
    return results


def track_video(path: str, max_hands: int) -> dict:
    """MediaPipe Hands over every frame of the video at ``path``, timed (module docstring)."""
    import time

    import cv2
    import mediapipe as mp

    capture = cv2.VideoCapture(path)
    if not capture.isOpened():
        raise SystemExit(f"{path}: not a readable video")
    frames = []
    with mp.solutions.hands.Hands(
        static_image_mode=False, max_num_hands=max_hands, model_complexity=1, min_detection_confidence=0.5
    ) as hands:
        started = time.perf_counter()
        while True:
            ok, image = capture.read()
            if not ok:
                break
            height, width = image.shape[:2]
            found = hands.process(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
            first = (found.multi_hand_landmarks or [None])[0]
            frames.append(None if first is None else [[p.x * width, p.y * height] for p in first.landmark])
        seconds = time.perf_counter() - started
    return {"seconds": seconds, "frames": len(frames), "uv": frames}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    images = commands.add_parser("images", help="hands in each of a list of images")
    images.add_argument("paths", type=Path, help="a JSON list of image paths")
    images.add_argument("out", type=Path, help="where to write the hands found, as JSON")
    images.add_argument("--max-hands", type=int, default=2)
    video = commands.add_parser("video", help="every frame of a video in tracking mode, timed")
    video.add_argument("video", type=Path)
    video.add_argument("out", type=Path)
    video.add_argument("--max-hands", type=int, default=1)
    args = parser.parse_args(argv)
    if args.command == "images":
        result = detect_images(json.loads(args.paths.read_text()), args.max_hands)
    else:
        result = track_video(str(args.video), args.max_hands)
    args.out.write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
