"""How long-running work talks to its caller without knowing who the caller is.

The same worker serves the command line, the tests and Blender's modal operator: each passes its own
``report(level, message)`` (levels ``"INFO"``, ``"WARNING"``, as Blender's ``Operator.report`` names them),
``progress(done, total)`` and ``should_cancel()``; by default messages go to the module's logger. Work that
is cancelled raises ``CaptureCancelledError`` and leaves no output behind.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from ..core.errors import HandMocapError

log = logging.getLogger(__name__)

Report = Callable[[str, str], None]
"""``report(level, message)``: level ``"INFO"`` or ``"WARNING"``; the message is one line."""

Progress = Callable[[int, int | None], None]
"""``progress(done, total)``: frames done so far and the expected total (``None`` when unknown)."""

ShouldCancel = Callable[[], bool]
"""``should_cancel()``: checked between frames; ``True`` stops the work."""


class CaptureCancelledError(HandMocapError):
    """The caller's ``should_cancel()`` returned ``True``; nothing was written."""


_LEVELS = {"INFO": logging.INFO, "WARNING": logging.WARNING, "ERROR": logging.ERROR}


def log_report(level: str, message: str) -> None:
    """The default ``Report``: the message to this module's logger at the matching level."""
    log.log(_LEVELS.get(level, logging.INFO), "%s", message)


def no_progress(done: int, total: int | None) -> None:
    """The default ``Progress``: nothing."""


def never_cancel() -> bool:
    """The default ``ShouldCancel``."""
    return False
