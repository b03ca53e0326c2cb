"""A long sequence's per-frame work a block of frames at a time, so that its temporaries stay a block's size (no bpy).

A capture's sequence stages (IKNet's input, the wrist's placement, turning rotations parent-relative and back) are
per frame; run over the whole sequence at once, each makes arrays as long as the clip beside the result. Over arrays
kept on disk (``disk_arrays``), the pages each block touched are released after it, so that they stay resident a
block at a time too.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from .disk_arrays import disk_array, release

BLOCK_FRAMES = 2048
"""Frames per block: about a minute of 30 fps footage, and a multiple of ``inference.runners.IKNET_BATCH``, so that
IKNet's calls are those of one pass over the sequence."""


def frame_blocks(count: int, *touched: np.ndarray) -> Iterator[slice]:
    """Consecutive slices of at most ``BLOCK_FRAMES`` frames covering ``range(count)``, in order; after each block's
    work, the ``touched`` arrays' pages are released (``disk_arrays.release``)."""
    for start in range(0, count, BLOCK_FRAMES):
        yield slice(start, min(start + BLOCK_FRAMES, count))
        release(*touched)


def gathered(values: np.ndarray, rows: np.ndarray, dtype: type | np.dtype | None = None) -> np.ndarray:
    """``values[rows]`` (as ``dtype``, else ``values``' own) in a new array on disk, gathered a block at a time.

    Args:
        values: ``(N, ...)`` rows.
        rows: ``(T,)`` integer indices into ``values``.
    """
    result = disk_array((len(rows), *values.shape[1:]), dtype or values.dtype)
    for part in frame_blocks(len(rows), values, result):
        result[part] = values[rows[part]]
    return result
