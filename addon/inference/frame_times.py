"""Frame times from a video container's timestamps, for footage whose frame rate varies.

Phones record at a variable rate: their frames lie 25 to 100 ms apart while the container states one average rate,
and timing such frames by ``index / fps`` puts frame 60 at 3.0 s when it was taken at 4.0 s. The video source keeps
the timestamp of each frame it decodes; ``variable_frame_times`` gives the capture's times from them where they
depart from ``index / fps`` by more than ``TOLERANCE_FRAMES`` anywhere, and ``None`` (keep ``index / fps``) where
they do not, so that constant-rate footage keeps whole frame numbers.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

TOLERANCE_FRAMES = 0.5
"""How far, in frame periods, a timestamp may lie from ``index / fps`` before the rate counts as variable."""


def variable_frame_times(indices: np.ndarray, stamps: Mapping[int, float], fps: float) -> np.ndarray | None:
    """``(T,)`` seconds of the frames ``indices`` from ``stamps`` (frame index → seconds from the container, for the
    frames that decoded), or ``None`` where the stamps follow ``index / fps`` within ``TOLERANCE_FRAMES`` (or are
    fewer than two, or not increasing, which a container without timestamps gives).

    A frame without a stamp (one that did not decode) is placed linearly between its neighbours' stamps, or a frame
    period per frame beyond the first or last one.
    """
    known = np.array(sorted(stamps), dtype=np.int64)
    if len(known) < 2:
        return None
    times = np.array([stamps[index] for index in known], dtype=np.float64)
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0.0):
        return None
    expected = times[0] + (known - known[0]) / fps
    if np.max(np.abs(times - expected)) <= TOLERANCE_FRAMES / fps:
        return None
    indices = np.asarray(indices, dtype=np.int64)
    result = np.interp(indices, known, times)
    before, after = indices < known[0], indices > known[-1]
    result[before] = times[0] - (known[0] - indices[before]) / fps
    result[after] = times[-1] + (indices[after] - known[-1]) / fps
    return result


def describe_rate(times: np.ndarray) -> str:
    """``"frames 25–100 ms apart, 20 fps on average"`` for ``(T,)`` increasing seconds (T ≥ 2)."""
    gaps = np.diff(times) * 1000.0
    average = (len(times) - 1) / (times[-1] - times[0])
    return f"frames {gaps.min():.0f}–{gaps.max():.0f} ms apart, {average:.3g} fps on average"
