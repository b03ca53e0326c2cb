"""What a capture file holds, in a few lines for ``handmocap info TAKE.npz`` (no bpy, no models)."""

from __future__ import annotations

import os

import numpy as np

from .key_plan import stretches
from .take import Take


def frame_spans(frame_index: np.ndarray, mask: np.ndarray) -> str:
    """The source frames where the ``(T,)`` bool ``mask`` holds, as ``"12-17, 40"`` (``frame_index`` ``(T,)``)."""
    return ", ".join(
        f"{frame_index[first]}" if first == last else f"{frame_index[first]}-{frame_index[last]}"
        for first, last in stretches(mask)
    )


def describe_take(take: Take, path: str | os.PathLike) -> str:
    """Lines describing ``take`` read from ``path``: the footage (frames, rate, size, focal, source) and per hand the
    frames it is in view (``CaptureResult.presence``), where it is absent, its confidence there, its shape and
    whether its wrist was placed."""
    layout = "two-hand layout" if len(take) > 1 else "one-hand layout"
    focal = f", focal {take.focal:.1f} px" if take.focal is not None else ""
    width, height = take.image_size
    lines = [
        f"{path}: {take.label} ({layout}), {take.num_frames} frames at {take.fps:g} fps of {take.source or 'unknown'}, "
        f"{width} x {height} px{focal}"
    ]
    for hand in take:
        present = hand.presence
        seen = int(present.sum())
        line = f"  {hand.hand} hand: in view on {seen} of {hand.num_frames} frames"
        if seen < hand.num_frames:
            line += f" (absent on {frame_spans(hand.frame_index, ~present)})"
        if seen:
            line += f"; mean joint confidence {float(hand.confidence[present].mean()):.2f} there"
        line += f"; largest |β| {float(np.abs(hand.beta).max()):.2f}"
        line += "; wrist placed in the camera" if hand.root_cam is not None else "; wrist not placed"
        lines.append(line)
    return "\n".join(lines)
