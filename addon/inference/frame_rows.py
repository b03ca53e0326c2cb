"""Per-frame rows of one shape, appended a frame at a time to a temporary file: no memory that grows (no bpy).

A capture keeps a few small arrays per frame (DetNet's joints and confidences) until the sequence stages run. Kept
as a Python list of arrays, each frame's rows cost their object headers and pointers on top of their numbers, and
joining them makes a second copy of all of them; held in memory at all, they grow the process with the clip.
``FrameRows`` fills blocks of ``BLOCK_ROWS`` rows on disk (``core.disk_arrays``), releasing each once it is full,
and ``take`` copies them into one array on disk.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from ..core.disk_arrays import disk_array, release
from ..core.skeleton import NUM_JOINTS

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

    def __len__(self) -> int:
        return self._count

    def append(self, row: np.ndarray) -> None:
        """Copy one ``shape`` row in (cast to the buffer's dtype)."""
        if np.shape(row) != self.shape:
            raise ValueError(f"a row of shape {np.shape(row)}; this buffer holds rows of {self.shape}")
        filled = self._count % BLOCK_ROWS
        if filled == 0:
            self._blocks.append(disk_array((BLOCK_ROWS, *self.shape), self.dtype))
        self._blocks[-1][filled] = row
        self._count += 1
        if filled == BLOCK_ROWS - 1:
            release(self._blocks[-1])

    def drop_last(self, count: int) -> None:
        """Remove the last ``count`` rows appended (at most all of them)."""
        self._count = max(self._count - count, 0)
        self._blocks = self._blocks[: -(-self._count // BLOCK_ROWS)]

    def fill_last(self, count: int, value: float) -> None:
        """Set every element of the last ``count`` rows appended (at most all of them) to ``value``."""
        first = max(self._count - count, 0)
        for start, rows in self._filled():
            if start + len(rows) > first:
                rows[max(first - start, 0) :] = value

    def mean(self) -> float:
        """The mean of every element appended (0 when empty)."""
        if not self._count:
            return 0.0
        total = sum(float(np.sum(rows, dtype=np.float64)) for _, rows in self._filled())
        return total / (self._count * int(np.prod(self.shape)))

    def take(self) -> np.ndarray:
        """``(N, *shape)`` every row in order, on disk; the buffer is empty afterwards."""
        taken = disk_array((self._count, *self.shape), self.dtype)
        for start, rows in self._filled():
            taken[start : start + len(rows)] = rows
            release(taken, rows)
        self._blocks, self._count = [], 0
        return taken

    def _filled(self) -> Iterator[tuple[int, np.ndarray]]:
        """Each block's first row number and its filled rows, in order."""
        for start, block in zip(range(0, self._count, BLOCK_ROWS), self._blocks, strict=True):
            yield start, block[: self._count - start]


class JointRows:
    """DetNet's joints on the frames of one view or track, appended a frame at a time, on disk (``FrameRows``):
    ``index`` ``(K,)`` frame numbers, ``uv`` ``(K, 21, 2)``, ``xyz`` ``(K, 21, 3)`` and ``confidence`` ``(K, 21)`` of
    ``dtype``."""

    def __init__(self, dtype: type | np.dtype = np.float32) -> None:
        self.index = FrameRows((), np.int64)
        self.uv = FrameRows((NUM_JOINTS, 2), dtype)
        self.xyz = FrameRows((NUM_JOINTS, 3), dtype)
        self.confidence = FrameRows((NUM_JOINTS,), dtype)

    def __len__(self) -> int:
        return len(self.index)

    def append(self, index: int, uv: np.ndarray, xyz: np.ndarray, confidence: np.ndarray) -> None:
        """Record frame ``index``'s ``(21, 2)`` uv, ``(21, 3)`` xyz and ``(21,)`` confidence."""
        self.index.append(np.int64(index))
        self.uv.append(uv)
        self.xyz.append(xyz)
        self.confidence.append(confidence)

    def clear_confidence(self, count: int) -> None:
        """Zero the confidence of the last ``count`` frames recorded: kept in time, they read as frames without a
        hand."""
        self.confidence.fill_last(count, 0.0)

    def drop_last(self, count: int) -> None:
        """Take back the last ``count`` frames recorded."""
        for rows in (self.index, self.uv, self.xyz, self.confidence):
            rows.drop_last(count)
