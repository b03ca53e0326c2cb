"""Fixtures shared by the plain tests."""

from collections.abc import Iterator

import numpy as np
import pytest
import torch

from addon.core.assets import DETNET_MODEL, SAMPLE_CLIP, SAMPLE_TRUTH, asset_path
from addon.core.capture_result import CaptureResult
from addon.inference.frame_source import FrameRange, open_frame_source
from addon.inference.runners import DetNetRunner
from addon.inference.tracker import framed_box


@pytest.fixture
def one_thread() -> Iterator[None]:
    """One intra-op thread for a test that trains (restored after it)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def sample_crops() -> np.ndarray:
    """``(18, 224, 224, 3)``: every fifth frame of the sample, framed around its true joints as the tracker frames."""
    framing = DetNetRunner(asset_path(DETNET_MODEL)).framing
    frames = [frame.image for frame in open_frame_source(asset_path(SAMPLE_CLIP), FrameRange(step=5)).frames()]
    truth = CaptureResult.load(asset_path(SAMPLE_TRUTH)).joints_uv[::5]
    return np.stack([framed_box(uv, framing, 32.0).extract(image) for image, uv in zip(frames, truth, strict=True)])
