"""Seconds per pipeline stage, for ``handmocap bench`` (the capture runs the same with or without it)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

STAGES: tuple[str, ...] = (
    *("decode", "detector", "crop", "detnet", "shape", "iknet", "filter", "placement", "overlay", "save"),
)


class StageTimes:
    """Seconds spent per pipeline stage (``STAGES``), accumulated over one or more captures."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = dict.fromkeys(STAGES, 0.0)
        self.detnet_crops = 0
        """Crops DetNet ran on (a search runs it on several per frame)."""
        self.searches = 0
        """Frames on which the tracker searched for the hand."""

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Add the time spent inside the ``with`` block to stage ``name``."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] += time.perf_counter() - start
