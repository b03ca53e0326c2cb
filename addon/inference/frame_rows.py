"""Per-frame rows of one shape, appended a frame at a time to a temporary file: no memory that grows (no bpy).

A capture keeps a few small arrays per frame (DetNet's joints and confidences) until the sequence stages run. Kept
as a Python list of arrays, each frame's rows cost their object headers and pointers on top of their numbers, and
joining them makes a second copy of all of them; held in memory at all, they grow the process with the clip.
``FrameRows`` fills blocks of ``BLOCK_ROWS`` rows on disk (``core.disk_arrays``), releasing each once it is full,
and ``take`` copies them into one array on disk.
"""

from __future__ import annotations

import numpy as np

from ..core.disk_arrays import disk_array, release

BLOCK_ROWS = 4096
"""Rows a block holds: about 2 minutes of 30 fps footage."""


class FrameRows:
    """Rows of shape ``shape`` and dtype ``dtype``, one appended per frame.

    ``append(row)`` copies a row in; ``take()`` returns all of them as one ``(N, *shape)`` array (on disk) and empties
    the buffer.
    """

    def __init__(self, shape: tuple[int, ...], dtype: type | np.dtype = np.float32) -> None:
        self.shape, self.dtype = tuple(shape), np.dtype(dtype)
        self._blocks: list[np.ndarray] = []
        self._count = 0
        self._total = 0.0

    def __len__(self) -> int:
        return self._count

    def append(self, row: np.ndarray) -> None:
        """Copy one ``shape`` row in (cast to the buffer's dtype)."""
        if np.shape(row) != self.shape:
            raise ValueError(f"a row of shape {np.shape(row)}; this buffer holds rows of {self.shape}")
        filled = self._count % BLOCK_ROWS
        if filled == 0:
            self._blocks.append(disk_array((BLOCK_ROWS, *self.shape), self.dtype))
        block = self._blocks[-1]
        block[filled] = row
        self._total += float(np.sum(block[filled], dtype=np.float64))
        self._count += 1
        if filled == BLOCK_ROWS - 1:
            release(block)

    def drop_last(self, count: int) -> None:
        """Remove the last ``count`` rows appended (at most all of them)."""
        kept = max(self._count - count, 0)
        for row in range(kept, self._count):
            self._total -= float(np.sum(self._blocks[row // BLOCK_ROWS][row % BLOCK_ROWS], dtype=np.float64))
        self._blocks = self._blocks[: -(-kept // BLOCK_ROWS)]
        self._count = kept

    def mean(self) -> float:
        """The mean of every element appended (0 when empty)."""
        return self._total / (self._count * int(np.prod(self.shape))) if self._count else 0.0

    def take(self) -> np.ndarray:
        """``(N, *shape)`` every row in order, on disk; the buffer is empty afterwards."""
        rows = disk_array((self._count, *self.shape), self.dtype)
        for start, block in zip(range(0, self._count, BLOCK_ROWS), self._blocks, strict=True):
            end = min(start + BLOCK_ROWS, self._count)
            rows[start:end] = block[: end - start]
            release(rows, block)
        self._blocks, self._count, self._total = [], 0, 0.0
        return rows
