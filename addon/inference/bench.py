"""``handmocap bench``: one capture with per-stage timings, on the bundled sample clip or a given input.

The table lists seconds per stage (``timing.STAGES``: decode, palm detector, crop, DetNet, shape, IKNet, filter,
placement), milliseconds per frame, and end-to-end frames per second over the whole ``run_capture`` call (model loading
excluded, decoding included). Timings are for reading, not for tests.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..core.assets import SAMPLE_CLIP, asset_path
from .pipeline import CaptureModels, CaptureSettings, run_capture
from .report import Report, log_report
from .timing import StageTimes

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BenchResult:
    """One bench run: what ran, its stage times and its wall time."""

    input: Path
    frames: int
    image_size: tuple[int, int]
    times: StageTimes
    seconds: float
    settings: CaptureSettings

    def table(self) -> str:
        """The stage table as text lines."""
        settings = self.settings
        width, height = self.image_size
        lines = [
            f"handmocap bench: {self.input}",
            f"  {self.frames} frames, {width} x {height}, crop {settings.crop}, hand {settings.hand}, "
            f"provider {settings.provider}, threads {settings.threads or 'default'}, crop views {settings.crop_views}",
            f"  {'stage':<11}{'total s':>9}{'ms/frame':>10}{'share':>8}",
        ]
        for stage, seconds in self.times.seconds.items():
            if stage in ("overlay", "save") and seconds == 0.0:
                continue
            share = seconds / self.seconds if self.seconds else 0.0
            lines.append(f"  {stage:<11}{seconds:>9.3f}{1000 * seconds / self.frames:>10.2f}{share:>8.1%}")
        other = self.seconds - sum(self.times.seconds.values())
        lines.append(f"  {'other':<11}{other:>9.3f}{1000 * other / self.frames:>10.2f}{other / self.seconds:>8.1%}")
        lines.append(
            f"  {'end to end':<11}{self.seconds:>9.3f}{1000 * self.seconds / self.frames:>10.2f}"
            f"   {self.frames / self.seconds:.1f} fps"
        )
        lines.append(
            f"  DetNet ran on {self.times.detnet_crops} crops ({self.times.detnet_crops / self.frames:.2f} per frame, "
            f"{self.times.searches} searches), {settings.crop_views} views each"
        )
        return "\n".join(lines)


def run_bench(
    footage: Path | None, settings: CaptureSettings | None = None, report: Report = log_report
) -> BenchResult:
    """Time one capture of ``footage`` (``None``: the bundled sample clip).

    Args:
        footage: a video, image or folder.
        settings: the capture's options (their ``input`` is replaced); defaults otherwise.

    Models are loaded and warmed up on one crop before the clock starts.
    """
    footage = footage or asset_path(SAMPLE_CLIP)
    settings = replace(settings or CaptureSettings(input=footage), input=footage)
    models = CaptureModels.load(settings)
    size = models.detnet.crop_size
    models.detnet(np.zeros((1, size, size, 3), dtype=np.uint8))
    if models.detector is not None:
        models.detector(np.zeros((size, size, 3), dtype=np.uint8))
    times = StageTimes()
    start = time.perf_counter()
    result = run_capture(settings, report=report, times=times, models=models)
    seconds = time.perf_counter() - start
    return BenchResult(footage, result.num_frames, result.image_size, times, seconds, settings)
