"""Labelled real-photo sets for ``evaluate_real``, assembled from public repositories' own files (evaluation only).

    .venv/bin/python -m training.evaluation.real_sets hand-graph-cnn --folder CHECKOUT/data/real_world_testset \\
        --side left
    .venv/bin/python -m training.evaluation.real_sets cmu-manual --git-dir CPM_PYTORCH.git --out REAL/cmu_manual

The smaller sets from samples and test fixtures (``cmu-manual``, ``uci-hand``, ``panoptic-sample``,
``coco-wholebody-1000``, ``tfjs-hands``, ``tfjs-asl-video``) are read from their repositories' git directories at
pinned commits: ``training.evaluation.fixture_sets``.

**hand-graph-cnn** (github:3d-hand-shape/hand-graph-cnn, ``data/real_world_testset``; the authors' real-world test
set, 583 photos of one hand): ``images/*.jpg`` are square crops of the camera's frames, ``params.mat`` holds each
one's camera (``cam_param``: fx, fy, u0, v0 of the full frame, pixels) and crop (``bbox``: x, y, width, height in the
full frame), ``pose_gt.mat`` the 21 labelled joints in camera coordinates (``(583, 21, 3)``, z forward; the order of
DESIGN.md: wrist, then each finger from the thumb, base to tip). Each joint is projected into the full frame and
carried into the crop (shifted by the box's corner, scaled by the image side over the box width). ``--side``: the
hand's side where known (this set's hands are left hands), so a DetNet reads it as that side.

The result, ``labels_21kp.json`` in ``--folder`` (``evaluate_real``'s format), stays on this machine: such photos
are never committed and never trained on (README, "Training and export").
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.io import loadmat

from addon.core.skeleton import NUM_JOINTS

from .fixture_sets import FIXTURE_SETS, write_fixture_set

HAND_GRAPH_CNN_SOURCE = "github:3d-hand-shape/hand-graph-cnn data/real_world_testset (params.mat, pose_gt.mat, images/)"


def project_into_crops(
    joints: np.ndarray, cameras: np.ndarray, boxes: np.ndarray, image_sides: np.ndarray
) -> np.ndarray:
    """``(N, 21, 3)`` camera-frame joints → ``(N, 21, 2)`` pixels of each crop image: pinhole projection with
    ``cameras`` ``(N, 4)`` fx, fy, u0, v0, then the crop ``boxes`` ``(N, 4)`` x, y, width, height of the full frame,
    resized to ``image_sides`` ``(N,)`` pixels (the crop image's height)."""
    joints, cameras, boxes = (np.asarray(a, dtype=np.float64) for a in (joints, cameras, boxes))
    fx, fy, u0, v0 = (cameras[:, None, k] for k in range(4))
    u = fx * joints[..., 0] / joints[..., 2] + u0
    v = fy * joints[..., 1] / joints[..., 2] + v0
    scale = np.asarray(image_sides, dtype=np.float64)[:, None] / boxes[:, None, 2]
    return np.stack([(u - boxes[:, None, 0]) * scale, (v - boxes[:, None, 1]) * scale], axis=-1)


def hand_graph_cnn_labels(folder: Path, side: str | None) -> dict[str, Any]:
    """``evaluate_real``'s labels for ``folder`` (a ``real_world_testset`` checkout; module docstring)."""
    try:
        params, poses = loadmat(folder / "params.mat"), loadmat(folder / "pose_gt.mat")
        paths = [str(path).strip() for path in params["image_path"]]
        cameras, boxes, joints = params["cam_param"], params["bbox"], poses["pose_gt"]
    except (OSError, KeyError, ValueError) as error:
        raise ValueError(f"{folder}: not hand-graph-cnn's real_world_testset ({error})") from error
    if joints.shape != (len(paths), NUM_JOINTS, 3) or cameras.shape != (len(paths), 4) or boxes.shape != cameras.shape:
        raise ValueError(f"{folder}: {len(paths)} images but joints {joints.shape}, cameras {cameras.shape}")
    sides = []
    for path in paths:
        image = cv2.imread(str(folder / path), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"{folder / path}: not a readable image")
        sides.append(image.shape[0])
    uv = project_into_crops(joints, cameras, boxes, np.asarray(sides))
    images = {
        path: {"hands": [{"kp": [[round(float(x), 2), round(float(y), 2), 1] for x, y in points], "side": side}]}
        for path, points in zip(paths, uv, strict=True)
    }
    return {"label_kind": "human-labelled dataset", "source": HAND_GRAPH_CNN_SOURCE, "images": images}


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("set", choices=("hand-graph-cnn", *FIXTURE_SETS), help="which repository's files")
    parser.add_argument("--folder", type=Path, help="hand-graph-cnn: the set's folder in a checkout")
    parser.add_argument("--side", choices=("left", "right"), help="hand-graph-cnn: the hands' side, where known")
    parser.add_argument("--git-dir", type=Path, nargs="+", help="the other sets: their repositories' git directories")
    parser.add_argument("--out", type=Path, help="the other sets: the folder to write")
    args = parser.parse_args(argv)
    try:
        if args.set == "hand-graph-cnn":
            if args.folder is None:
                parser.error("hand-graph-cnn needs --folder")
            labels = hand_graph_cnn_labels(args.folder, args.side)
            (args.folder / "labels_21kp.json").write_text(json.dumps(labels) + "\n")
            written, count = args.folder / "labels_21kp.json", len(labels["images"])
        else:
            if args.git_dir is None or args.out is None:
                parser.error(f"{args.set} needs --git-dir and --out")
            written, count = args.out / "labels_21kp.json", write_fixture_set(args.set, args.git_dir, args.out)
    except (OSError, ValueError) as error:
        parser.error(str(error))
    print(f"{written}: {count} labelled hands")


if __name__ == "__main__":
    main()
