"""This project's ``.npz`` files: written with ``zipfile`` as ``np.savez_compressed`` writes them, read back member by
member: only the members the reader names, each size checked from the zip's and the ``.npy``'s headers before
anything is inflated, no pickles, and errors that name the file."""

from __future__ import annotations

import math
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import IO

import numpy as np

from .disk_arrays import release
from .errors import HandMocapError

MAX_HEADER_BYTES = 10_000
"""Largest ``.npy`` header read (numpy's own default limit); a member may exceed its array's limit by this much."""

ARRAY_KINDS = "biufcUS"
"""dtype kinds a member may hold: bool, integers, floats, complex, text; never objects (pickles) or raw records."""

_CHUNK = 1 << 20


def write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Write ``arrays`` (name → array) as a compressed ``.npz`` at ``path``, one ``name.npy`` member each.

    The ``with`` blocks close every member and the archive even when a write fails, so a failure is one
    ``OSError`` here and never a second one later from ``ZipFile.__del__``.

    Raises:
        OSError: the file could not be written (a full disk, a lost folder).
    """
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as archive:
        for name, value in arrays.items():
            with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
            release(value)  # an array on disk: its pages resident one member at a time


def read_npz(path: Path, error: type[HandMocapError], what: str, limits: Mapping[str, int]) -> dict[str, np.ndarray]:
    """The members of the ``.npz`` at ``path`` that ``limits`` names and the file holds; other members are not read.

    Args:
        error: the ``HandMocapError`` subclass to raise.
        what: what the file should be (``"capture"``), for messages.
        limits: member name → the most bytes its array may hold. A member is refused before it is inflated when the
            zip declares more than that (plus a header), or its ``.npy`` header declares a larger array or an object
            (pickled) or record dtype.

    Raises:
        error: a missing file, one that is not a readable ``.npz``, or a member over its limit; the message names
            the file, and the member where one is at fault.
    """
    try:
        with zipfile.ZipFile(path) as archive:
            infos = {info.filename.removesuffix(".npy"): info for info in archive.infolist()}
            return {
                name: _read_member(archive, infos[name], limits[name], f"{path}: {what} member {name}", error)
                for name in limits
                if name in infos
            }
    except error:
        raise
    except FileNotFoundError:
        raise error(f"{path}: no such {what} file") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError) as problem:
        raise error(f"{path}: not a readable .npz {what} ({problem})") from None


def _read_member(
    archive: zipfile.ZipFile, info: zipfile.ZipInfo, limit: int, label: str, error: type[HandMocapError]
) -> np.ndarray:
    """One member's array, its declared sizes checked first (``read_npz``)."""
    if info.file_size > limit + MAX_HEADER_BYTES:
        raise error(f"{label} declares {info.file_size:,} bytes, over its limit of {limit:,}")
    with archive.open(info) as member:
        shape, fortran, dtype = _read_header(member, label, error)
        if dtype.kind not in ARRAY_KINDS or dtype.hasobject or dtype.names is not None:
            raise error(f"{label} holds {dtype}, not numbers or text")
        count = math.prod(shape)
        if count * dtype.itemsize > limit:
            dims = " x ".join(map(str, shape)) or "one"
            size = count * dtype.itemsize
            raise error(f"{label} declares {dims} {dtype} ({size:,} bytes), over its limit of {limit:,}")
        array = np.empty(count, dtype=dtype)
        _read_into(member, array.view(np.uint8) if count else np.empty(0, np.uint8), label, error)
        if member.read(1):
            raise error(f"{label} holds more data than its header declares")
    return array.reshape(shape, order="F" if fortran else "C")


def _read_header(member: IO[bytes], label: str, error: type[HandMocapError]) -> tuple[tuple[int, ...], bool, np.dtype]:
    version = np.lib.format.read_magic(member)
    if version == (1, 0):
        return np.lib.format.read_array_header_1_0(member, max_header_size=MAX_HEADER_BYTES)
    if version == (2, 0):
        return np.lib.format.read_array_header_2_0(member, max_header_size=MAX_HEADER_BYTES)
    raise error(f"{label} is .npy version {version[0]}.{version[1]}, expected 1.0 or 2.0")


def _read_into(member: IO[bytes], buffer: np.ndarray, label: str, error: type[HandMocapError]) -> None:
    """Fill the ``uint8`` ``buffer`` from ``member`` a chunk at a time (no second copy of the whole array)."""
    done = 0
    while done < len(buffer):
        chunk = member.read(min(_CHUNK, len(buffer) - done))
        if not chunk:
            raise error(f"{label} ends after {done:,} of its {len(buffer):,} bytes")
        buffer[done : done + len(chunk)] = np.frombuffer(chunk, dtype=np.uint8)
        done += len(chunk)
