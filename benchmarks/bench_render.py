"""The training renderer's throughput and determinism: the same images rendered twice from one seed.

    .venv/bin/python benchmarks/bench_render.py [--count 64] [--shard-size 32] [--samples 8] [--threads 0]

Runs ``training.render.render_data`` into two temporary folders with the same seed and settings, prints the images
per hour of each run, whether every label array of the two runs is identical, and the largest mean absolute
difference between an image and its twin (8-bit units; Cycles may differ by a few levels between runs where
threads finish tiles in a different order).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("BLENDER_USER_RESOURCES", str(Path(__file__).resolve().parents[1] / ".blender_user"))

import cv2
import numpy as np

from training import render_data  # imports bpy, after the user folder is redirected


def render(out: Path, args: argparse.Namespace) -> float:
    """Render the benchmark's images into ``out``; returns the seconds it took."""
    start = time.perf_counter()
    render_data.main(
        [
            *("--out", str(out), "--count", str(args.count), "--seed", "0", "--samples", str(args.samples)),
            *("--shard-size", str(args.shard_size), "--threads", str(args.threads)),
        ]
    )
    return time.perf_counter() - start


def shard_labels(out: Path) -> list[dict[str, np.ndarray]]:
    """Every shard's labels, in shard order."""
    labels = []
    for path in sorted(out.glob("shard_*/labels.npz")):
        with np.load(path) as data:
            labels.append({name: data[name] for name in data.files})
    return labels


def largest_image_difference(first: Path, second: Path) -> float:
    """Largest mean absolute difference (8-bit units, RGBA) between an image of ``first`` and its twin."""
    worst = 0.0
    for path in sorted(first.glob("shard_*/*.png")):
        a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.float64)
        b = cv2.imread(str(second / path.relative_to(first)), cv2.IMREAD_UNCHANGED).astype(np.float64)
        worst = max(worst, float(np.abs(a - b).mean()))
    return worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=64)
    parser.add_argument("--shard-size", type=int, default=32)
    parser.add_argument("--samples", type=int, default=8)
    parser.add_argument("--threads", type=int, default=0, help="Cycles threads (0: all cores)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        first, second = Path(folder) / "first", Path(folder) / "second"
        seconds = [render(first, args), render(second, args)]
        a, b = shard_labels(first), shard_labels(second)
        identical = len(a) == len(b) and all(
            x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x) for x, y in zip(a, b, strict=True)
        )
        difference = largest_image_difference(first, second)
    for run, elapsed in enumerate(seconds, 1):
        print(f"run {run}: {args.count} images in {elapsed:.1f} s = {args.count / elapsed * 3600:.0f} images per hour")
    print(f"labels identical: {identical}; largest mean image difference: {difference:.3f} / 255")


if __name__ == "__main__":
    main()
