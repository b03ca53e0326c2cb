"""Files per minute of ``handmocap batch`` on this machine, for 1 and 2 local Dask workers.

    .venv/bin/python benchmarks/bench_batch.py [--clips 8] [--workers 1 2] [--crop-views 5]

Copies the bundled sample clip (``assets/samples/hand.mp4``: 90 frames, 400 × 300) ``--clips`` times, then for
each worker count converts them all to ``.npz`` into a fresh folder on a new loopback LocalCluster (one Dask
thread per worker, onnxruntime threads = cores ÷ workers) and prints the files per minute end to end (cluster
start and model loading included) and the mean seconds of one file on its worker.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import tempfile
from pathlib import Path

import numpy as np

from addon.batch.jobs import plan_jobs
from addon.batch.runner import run_batch
from addon.batch.worker import usable_cores
from addon.core.assets import SAMPLE_CLIP, asset_path
from addon.inference.crop_views import CROP_VIEW_COUNTS, DEFAULT_CROP_VIEWS
from addon.inference.pipeline import CaptureSettings


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=8)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--crop", choices=("track", "full"), default="track")
    parser.add_argument("--crop-views", type=int, choices=CROP_VIEW_COUNTS, default=DEFAULT_CROP_VIEWS)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)

    with tempfile.TemporaryDirectory(prefix="bench_batch.") as scratch:
        root = Path(scratch)
        (root / "in").mkdir()
        sample = asset_path(SAMPLE_CLIP)
        clips = [Path(shutil.copy(sample, root / "in" / f"clip{i}.mp4")) for i in range(args.clips)]
        print(
            f"{args.clips} copies of {sample.name} (--crop {args.crop}, --crop-views {args.crop_views}), "
            f"{usable_cores()} cores"
        )
        for workers in args.workers:
            out = root / f"out{workers}"
            out.mkdir()
            settings = CaptureSettings(input=root, crop=args.crop, crop_views=args.crop_views)
            jobs = plan_jobs(clips, out, "npz", settings)
            summary = run_batch(jobs, workers=workers)
            assert summary.ok and len(summary.converted) == args.clips, summary.text()
            per_file = np.mean([report.seconds for report in summary.converted])
            print(
                f"  {workers} worker(s): {args.clips / summary.seconds * 60:6.1f} files/min "
                f"({summary.seconds:.1f} s in all, {per_file:.2f} s per file on its worker)"
            )


if __name__ == "__main__":
    main()
