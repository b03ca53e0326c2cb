"""``handmocap bench``: one capture with per-stage timings, on the bundled sample clip, a given input, or a
clip synthesised into a temporary folder while no sample ships.

The table lists seconds per stage (``pipeline.STAGES``: decode, crop, DetNet, shape, IKNet, filter, placement),
milliseconds per frame, and end-to-end frames per second over the whole ``run_capture`` call (model loading
excluded, decoding included). Timings are for reading, not for tests.
"""

from __future__ import annotations

import logging
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from ..core.assets import asset_path
from .pipeline import CaptureModels, CaptureSettings, run_capture
from .report import Report, log_report
from .timing import StageTimes

log = logging.getLogger(__name__)

SAMPLE_CLIP = "sample/hand.mp4"
"""The bundled sample footage, relative to ``assets/``, once it ships."""

SYNTHETIC_FRAMES = 120
SYNTHETIC_SIZE = (640, 480)
SYNTHETIC_FPS = 30.0


def synthesize_clip(path: Path, frames: int = SYNTHETIC_FRAMES, size: tuple[int, int] = SYNTHETIC_SIZE) -> Path:
    """Write an mp4 of a hand-coloured palm with five fingers sliding across a textured background.

    Not a hand DetNet will recognise: it stands in for footage of the same size and length, for timing only.
    """
    width, height = size
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), SYNTHETIC_FPS, size)
    rng = np.random.default_rng(0)
    background = cv2.GaussianBlur(rng.integers(0, 255, (height, width, 3), dtype=np.uint8), (0, 0), 8)
    skin = (120, 150, 210)  # BGR
    try:
        for index in range(frames):
            phase = index / max(frames - 1, 1)
            x = int(width * (0.25 + 0.5 * phase))
            y = int(height * (0.5 + 0.15 * np.sin(2 * np.pi * phase)))
            scale = min(width, height) / 480
            image = background.copy()
            cv2.ellipse(image, (x, y), (int(55 * scale), int(65 * scale)), 0, 0, 360, skin, -1)
            for finger, angle in enumerate((-75, -30, -10, 10, 30)):
                length = (70 if finger == 0 else 95 - 8 * abs(finger - 2)) * scale
                bend = np.radians(angle - 90 + 20 * np.sin(4 * np.pi * phase + finger))
                tip = (int(x + length * 1.6 * np.cos(bend)), int(y + length * 1.6 * np.sin(bend)))
                cv2.line(image, (x, y), tip, skin, int(22 * scale))
            writer.write(image)
    finally:
        writer.release()
    return path


@dataclass(frozen=True)
class BenchResult:
    """One bench run: what ran, its stage times and its wall time."""

    input: Path
    note: str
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
            f"handmocap bench: {self.input}{f' ({self.note})' if self.note else ''}",
            f"  {self.frames} frames, {width} x {height}, crop {settings.crop}, hand {settings.hand}, "
            f"provider {settings.provider}, threads {settings.threads or 'default'}",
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
            f"{self.times.searches} searches)"
        )
        return "\n".join(lines)


def run_bench(
    footage: Path | None, settings: CaptureSettings | None = None, report: Report = log_report
) -> BenchResult:
    """Time one capture of ``footage`` (``None``: the sample clip, or a synthesised one while none ships).

    Args:
        footage: a video, image or folder.
        settings: the capture's options (their ``input`` is replaced); defaults otherwise.

    Models are loaded and warmed up on one crop before the clock starts.
    """
    with tempfile.TemporaryDirectory(prefix="handmocap-bench-") as folder:
        note = ""
        if footage is None:
            try:
                footage = asset_path(SAMPLE_CLIP)
            except FileNotFoundError:
                footage = synthesize_clip(Path(folder) / "synthetic.mp4")
                note = "synthesised into a temporary folder: no sample clip ships yet; DetNet finds no hand in it"
        settings = replace(settings or CaptureSettings(input=footage), input=footage)
        models = CaptureModels.load(settings)
        models.detnet(np.zeros((1, 128, 128, 3), dtype=np.uint8))
        times = StageTimes()
        start = time.perf_counter()
        result = run_capture(settings, report=report, times=times, models=models)
        seconds = time.perf_counter() - start
        return BenchResult(footage, note, result.num_frames, result.image_size, times, seconds, settings)
