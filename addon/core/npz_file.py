"""Reading this project's ``.npz`` files: every array, no pickles, errors that name the file."""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path

import numpy as np

from .errors import HandMocapError


def read_npz(path: Path, error: type[HandMocapError], what: str) -> dict[str, np.ndarray]:
    """All arrays of the ``.npz`` at ``path``.

    Raises:
        error: (a ``HandMocapError`` subclass) for a missing file or one that is not a readable ``.npz``;
            the message names the file and ``what`` it should have been (e.g. ``"capture"``).
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except FileNotFoundError:
        raise error(f"{path}: no such {what} file") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as problem:
        raise error(f"{path}: not a readable .npz {what} ({problem})") from None
