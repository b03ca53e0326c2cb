"""MediaPipe Hands as the peer of evaluations and benchmarks: run inside its own venv, never by the product.

    /path/to/mediapipe-venv/bin/python benchmarks/mediapipe_peer.py images LIST.json OUT.json [--max-hands 2]

``LIST.json`` is a JSON list of image paths. Each image goes through MediaPipe Hands (``mediapipe.solutions.hands``,
static-image mode: the palm detector on every image, then the landmark network on each palm's crop;
``model_complexity=1``, the full models; detection confidence 0.5). ``OUT.json`` gets, per image in order, the hands
found: 21 landmarks in image pixels (x right, y down; joint order of DESIGN.md, which is MediaPipe's) and the
handedness MediaPipe reports with its score ("Left"/"Right" as MediaPipe names them, for a mirrored selfie image).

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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    images = commands.add_parser("images", help="hands in each of a list of images")
    images.add_argument("paths", type=Path, help="a JSON list of image paths")
    images.add_argument("out", type=Path, help="where to write the hands found, as JSON")
    images.add_argument("--max-hands", type=int, default=2)
    args = parser.parse_args(argv)
    paths = json.loads(args.paths.read_text())
    args.out.write_text(json.dumps(detect_images(paths, args.max_hands)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
