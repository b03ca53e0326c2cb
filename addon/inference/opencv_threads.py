"""OpenCV on one thread while a capture runs: its own pool would contend with onnxruntime's for the same cores.

A capture's crops are small (a 224 px warp, a region halved), and splitting them over OpenCV's threads gains less
than those threads cost onnxruntime, which runs on every core between them, and the thread decoding the next frame:
on 2 cores the capture is 2–11 % faster with OpenCV on one thread (``benchmarks/bench_vs_mediapipe.py``).

The setting is OpenCV's, for the whole process: captures running at once (a Dask worker with several threads) share
one count of those inside, and the first to start saves the setting that the last to end puts back.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import cv2

_lock = threading.Lock()
_inside = 0
_saved = 0


@contextmanager
def opencv_single_threaded() -> Iterator[None]:
    """OpenCV's thread count 1 inside the block, as it was once no capture is inside one (module docstring)."""
    global _inside, _saved
    with _lock:
        if _inside == 0:
            _saved = cv2.getNumThreads()
            cv2.setNumThreads(1)
        _inside += 1
    try:
        yield
    finally:
        with _lock:
            _inside -= 1
            if _inside == 0:
                cv2.setNumThreads(_saved)
