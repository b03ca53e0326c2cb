"""Files per minute of ``handmocap batch`` on this machine, for 1 and 2 local Dask workers.

    .venv/bin/python benchmarks/bench_batch.py [--clips 8] [--frames 30] [--size 320 240] [--workers 1 2]

Synthesises ``--clips`` short videos (``inference.bench.synthesize_clip``: a hand-coloured palm and fingers
sliding over a textured background, 320 × 240 by default; ``--size`` 640 480 for VGA), then for each worker count
converts them all to ``.npz`` into a fresh folder on a new loopback LocalCluster (one Dask thread per worker,
onnxruntime threads = cores ÷ workers) and prints the files per minute end to end (cluster start and model
loading included) and the mean seconds of one file on its worker.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
from pathlib import Path

import numpy as np

from addon.batch.jobs import plan_jobs
from addon.batch.runner import run_batch
from addon.batch.worker import usable_cores
from addon.inference.bench import synthesize_clip
from addon.inference.pipeline import CaptureSettings


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=8)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--size", type=int, nargs=2, default=[320, 240], metavar=("WIDTH", "HEIGHT"))
    parser.add_argument("--crop", choices=("track", "full"), default="track")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)

    with tempfile.TemporaryDirectory(prefix="bench_batch.") as scratch:
        root = Path(scratch)
        (root / "in").mkdir()
        size = tuple(args.size)
        clips = [synthesize_clip(root / "in" / f"clip{i}.mp4", args.frames, size) for i in range(args.clips)]
        shape = f"{size[0]} × {size[1]}, --crop {args.crop}"
        print(f"{args.clips} clips × {args.frames} frames ({shape}), {usable_cores()} cores")
        for workers in args.workers:
            out = root / f"out{workers}"
            out.mkdir()
            jobs = plan_jobs(clips, out, "npz", CaptureSettings(input=root, crop=args.crop))
            summary = run_batch(jobs, workers=workers)
            assert summary.ok and len(summary.converted) == args.clips, summary.text()
            per_file = np.mean([report.seconds for report in summary.converted])
            print(
                f"  {workers} worker(s): {args.clips / summary.seconds * 60:6.1f} files/min "
                f"({summary.seconds:.1f} s in all, {per_file:.2f} s per file on its worker)"
            )


if __name__ == "__main__":
    main()
