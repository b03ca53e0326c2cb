"""SIGTERM handled as Ctrl-C, for the command-line entry points.

Python turns SIGINT into ``KeyboardInterrupt``, so every ``finally`` and ``with`` block runs and staged files are
removed; SIGTERM (what ``kill``, a job scheduler or a container stop sends) would end the process on the spot and
leave hidden temporary files. Inside ``terminate_as_interrupt()`` it raises ``Terminated``, a ``KeyboardInterrupt``,
so that the same clean-up runs and the entry point reports it in one line.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType

INTERRUPTED_STATUS = 130
"""Exit status after Ctrl-C (128 + SIGINT), as shells report it."""

TERMINATED_STATUS = 143
"""Exit status after SIGTERM (128 + SIGTERM)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived; raised where Ctrl-C's ``KeyboardInterrupt`` would be."""


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    raise Terminated()


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises ``Terminated`` in the main thread; the earlier handler comes back after it.

    Outside the main thread (where Python cannot set handlers) the block runs unchanged.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def interrupt_status(interrupt: KeyboardInterrupt) -> tuple[int, str]:
    """The exit status and the word for an interrupt: ``(143, "terminated")`` after SIGTERM, else
    ``(130, "interrupted")``."""
    if isinstance(interrupt, Terminated):
        return TERMINATED_STATUS, "terminated"
    return INTERRUPTED_STATUS, "interrupted"
