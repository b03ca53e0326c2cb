"""OpenCV on one thread while a capture runs: its own pool would contend with onnxruntime's for the same cores.

A capture's crops are small (a 224 px warp, a region halved), and splitting them over OpenCV's threads gains less
than those threads cost onnxruntime, which runs on every core between them, and the thread decoding the next frame:
on 2 cores the capture is 2–11 % faster with OpenCV on one thread (``benchmarks/bench_vs_mediapipe.py``).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import cv2


@contextmanager
def opencv_single_threaded() -> Iterator[None]:
    """OpenCV's thread count set to 1 inside the block and put back as it was after it (the setting is global)."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)
