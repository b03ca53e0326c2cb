"""Files that appear whole or not at all, one at a time or as a set that is renamed into place together.

Every file the project writes goes through ``StagedFiles``: a writer gets a temporary path beside its target (in a
hidden folder ``.<stem>.XXXX`` of the target's folder, with the target's name, so its suffix too), and nothing is
renamed over a target until every file of the set is written and flushed. A failure anywhere (a full disk, an
error, Ctrl-C, SIGTERM handled as Ctrl-C) removes the temporary files and leaves every earlier file as it was.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path


class StagedFiles:
    """Temporary files for a set of targets; ``commit`` renames them over their targets, ``discard`` removes them."""

    def __init__(self) -> None:
        self._staged: list[tuple[Path, Path]] = []

    def stage(self, path: str | os.PathLike) -> Path:
        """A temporary path to write ``path``'s file at (its folder is created now, beside ``path``).

        Raises:
            OSError: the folder of ``path`` does not take a new entry (read-only, missing, no permission).
            ValueError: ``path`` is staged already.
        """
        path = Path(path)
        if any(target == path for target, _ in self._staged):
            raise ValueError(f"{path}: staged twice")
        folder = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.stem}."))
        self._staged.append((path, folder / path.name))
        return folder / path.name

    @property
    def targets(self) -> tuple[Path, ...]:
        """The staged targets, in the order they were staged."""
        return tuple(target for target, _ in self._staged)

    def commit(self) -> None:
        """Flush every temporary file to disk, then rename each over its target, in the order staged.

        Raises:
            OSError: a writer left no file, or a flush or rename failed; ``filename`` is the target. Nothing is
                renamed when a flush fails (the flushes come first), and the temporary files stay for ``discard``.
        """
        for target, temporary in self._staged:
            try:
                with open(temporary, "rb") as file:
                    os.fsync(file.fileno())
            except OSError as error:
                raise OSError(error.errno, error.strerror, str(target)) from None
        for target, temporary in self._staged:
            try:
                os.replace(temporary, target)
            except OSError as error:
                raise OSError(error.errno, error.strerror, str(target)) from None

    def discard(self) -> None:
        """Remove the temporary folders and whatever is left in them (nothing, after a commit)."""
        for _, temporary in self._staged:
            shutil.rmtree(temporary.parent, ignore_errors=True)
        self._staged.clear()


@contextlib.contextmanager
def staged_files() -> Iterator[StagedFiles]:
    """A new ``StagedFiles``, committed when the block succeeds and discarded in every case."""
    files = StagedFiles()
    try:
        yield files
        files.commit()
    finally:
        files.discard()


@contextlib.contextmanager
def joining(files: StagedFiles | None) -> Iterator[StagedFiles]:
    """``files`` itself, whose owner commits it, or (``None``) a new set committed when the block succeeds."""
    if files is not None:
        yield files
        return
    with staged_files() as own:
        yield own


@contextlib.contextmanager
def replacing(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write one file at, renamed over ``path`` when the block succeeds."""
    with staged_files() as files:
        yield files.stage(path)


def check_can_write(path: str | os.PathLike) -> None:
    """Raise ``OSError`` unless a file can be created beside ``path`` (in its folder), which ``StagedFiles`` needs.

    Tried for real (a hidden folder is made and removed), so a read-only mount or a folder without write permission
    is seen as the writer will see it (``os.access`` misses some); a full disk is not (that shows only when data is
    written).
    """
    os.rmdir(tempfile.mkdtemp(dir=Path(path).parent, prefix=".handmocap-check."))
