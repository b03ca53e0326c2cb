"""A long sequence's per-frame work a block of frames at a time, so that its temporaries stay a block's size (no bpy).

A capture's sequence stages (IKNet's input, the wrist's placement, turning rotations parent-relative and back) are
per frame; run over the whole sequence at once, each makes arrays as long as the clip beside the result.
"""

from __future__ import annotations

from collections.abc import Iterator

BLOCK_FRAMES = 2048
"""Frames per block: about a minute of 30 fps footage, and a multiple of ``inference.runners.IKNET_BATCH``, so that
IKNet's calls are those of one pass over the sequence."""


def frame_blocks(count: int) -> Iterator[slice]:
    """Consecutive slices of at most ``BLOCK_FRAMES`` frames covering ``range(count)``, in order."""
    for start in range(0, count, BLOCK_FRAMES):
        yield slice(start, min(start + BLOCK_FRAMES, count))
