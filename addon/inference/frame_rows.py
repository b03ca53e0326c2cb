"""Per-frame rows of one shape, appended a frame at a time into blocks: memory for the numbers only (no bpy).

A capture keeps a few small arrays per frame (DetNet's joints and confidences) until the sequence stages run. Kept
as a Python list of arrays, each frame's rows cost their object headers and pointers on top of their numbers, and
joining them makes a second copy of all of them; ``FrameRows`` fills preallocated blocks of ``BLOCK_ROWS`` frames
instead, and ``take`` joins the blocks once, releasing them.
"""

from __future__ import annotations

import numpy as np

BLOCK_ROWS = 4096
"""Frames per block: about 2 minutes of 30 fps footage."""


class FrameRows:
    """Rows of shape ``shape`` and dtype ``dtype``, one appended per frame.

    ``append(row)`` copies a row in; ``take()`` returns all of them as one ``(N, *shape)`` array and empties the
    buffer.
    """

    def __init__(self, shape: tuple[int, ...], dtype: type | np.dtype = np.float32) -> None:
        self.shape, self.dtype = tuple(shape), np.dtype(dtype)
        self._blocks: list[np.ndarray] = []
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def append(self, row: np.ndarray) -> None:
        """Copy one ``shape`` row in (cast to the buffer's dtype)."""
        if np.shape(row) != self.shape:
            raise ValueError(f"a row of shape {np.shape(row)}; this buffer holds rows of {self.shape}")
        filled = self._count % BLOCK_ROWS
        if filled == 0:
            self._blocks.append(np.empty((BLOCK_ROWS, *self.shape), dtype=self.dtype))
        self._blocks[-1][filled] = row
        self._count += 1

    def mean(self) -> float:
        """The mean of every element appended (0 when empty)."""
        if not self._count:
            return 0.0
        total = sum(float(np.sum(block, dtype=np.float64)) for block in self._blocks[:-1])
        total += float(np.sum(self._blocks[-1][: self._last_rows()], dtype=np.float64))
        return total / (self._count * int(np.prod(self.shape)))

    def take(self) -> np.ndarray:
        """``(N, *shape)`` every row in order; the buffer is empty afterwards."""
        if not self._blocks:
            return np.empty((0, *self.shape), dtype=self.dtype)
        self._blocks[-1] = self._blocks[-1][: self._last_rows()]
        rows = self._blocks[0] if len(self._blocks) == 1 else np.concatenate(self._blocks)
        self._blocks, self._count = [], 0
        return rows

    def _last_rows(self) -> int:
        """How many rows of the last block are filled."""
        return self._count - BLOCK_ROWS * (len(self._blocks) - 1)
