"""Per-frame arrays kept in a temporary file instead of the process's memory (no bpy).

A capture holds a few hundred numbers per frame (joints, rotations, confidences): for an hour of footage, hundreds
of megabytes that would otherwise grow the process with the clip's length. ``disk_array`` maps such an array from an
unnamed temporary file (``tempfile.TemporaryFile``: gone when the array is), so it reads and writes like any
``ndarray``; the stages that fill it work a block of frames at a time (``frame_blocks``) and ``release`` its pages
after each block, so what stays resident is one block, whatever the length. Released pages keep their contents in
the file (the system's page cache, which it may drop or write out as it needs); a later read maps them back.
"""

from __future__ import annotations

import logging
import math
import mmap
import os
import tempfile
from typing import IO

import numpy as np

log = logging.getLogger(__name__)

_ZERO_CHUNK = 1 << 20
"""Bytes of zeros written at a time where the system cannot allocate a file's space."""


def disk_array(shape: tuple[int, ...], dtype: type | np.dtype = np.float64) -> np.ndarray:
    """A zero-filled writable ``shape`` array of ``dtype`` mapped from a new temporary file.

    The file's space is taken up front (``posix_fallocate``, else written with zeros), so that a full disk is found
    here rather than by a write into the mapping; where the temporary folder cannot hold it (full, a file size limit,
    no such folder) the array is an ordinary one in memory, with a warning, and the capture goes on as before.
    """
    size = math.prod(shape) * np.dtype(dtype).itemsize
    if size == 0:
        return np.zeros(shape, dtype=dtype)
    try:
        with tempfile.TemporaryFile() as file:
            _allocate(file, size)
            return _mapped(file, shape, dtype)
    except OSError as error:
        log.warning("%s: no room for a %.1f MB array (%s); kept in memory", tempfile.gettempdir(), size / 1e6, error)
        return np.zeros(shape, dtype=dtype)


def _mapped(file: IO[bytes], shape: tuple[int, ...], dtype: type | np.dtype) -> np.ndarray:
    """The ``shape`` array of ``dtype`` that the open ``file`` holds from its start, mapped writable; the mapping
    keeps the file's contents after ``file`` is closed."""
    return np.frombuffer(mmap.mmap(file.fileno(), 0), dtype=dtype, count=math.prod(shape)).reshape(shape)


def _allocate(file: IO[bytes], size: int) -> None:
    """Give the empty ``file`` ``size`` bytes of zeros that the disk holds (not a sparse file's holes)."""
    if hasattr(os, "posix_fallocate"):
        os.posix_fallocate(file.fileno(), 0, size)
        return
    zeros = bytes(min(size, _ZERO_CHUNK))
    for start in range(0, size, _ZERO_CHUNK):
        file.write(zeros[: size - start])
    file.flush()


def release(*arrays: np.ndarray) -> None:
    """Drop the resident pages of each array that ``disk_array`` made (a view of one included),
    keeping their contents in its file; an ordinary array, or a system without ``madvise``, is left as it is."""
    for array in arrays:
        mapping = _mapping(array)
        if mapping is not None and hasattr(mapping, "madvise") and hasattr(mmap, "MADV_DONTNEED"):
            mapping.madvise(mmap.MADV_DONTNEED)


def _mapping(array: np.ndarray) -> mmap.mmap | None:
    """The ``mmap`` under ``array`` and its bases, ``None`` for an array in memory."""
    base = array
    while base is not None and not isinstance(base, mmap.mmap):
        base = getattr(base, "base", None)
        if isinstance(base, memoryview):
            base = base.obj
    return base
