"""The capture worker behind ``HANDMOCAP_OT_capture``: ``capture_take`` in a background thread, or to completion
in the caller's thread when Blender has no window.

Design: the whole numeric capture (decoding, DetNet, shape fit, IKNet, filters) runs in one worker thread;
onnxruntime and OpenCV release the GIL, so Blender's window stays responsive. This module never imports bpy:
the thread hands its progress, messages and outcome to the operator, which polls them from a timer on the main
thread and builds the rig and action there. Cancelling sets an event that ``run_capture`` checks between frames.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import TextIO

from ..core.errors import HandMocapError
from ..core.hand_model import HandModel
from ..core.take import Take
from ..inference.pipeline import CaptureModels, CaptureSettings, capture_take
from ..inference.report import Progress

log = logging.getLogger(__name__)

USER_ERRORS: tuple[type[Exception], ...] = (HandMocapError, FileNotFoundError)
"""Errors shown to the user as one message (as the command line does); anything else is a bug and re-raised."""


class CaptureJob:
    """One capture of ``settings``: run it with ``run()`` (blocking) or ``start()`` (a thread), then read
    ``result`` and ``hand_model``, or ``error``.

    Attributes:
        done, total: frames read so far and the expected total (``None`` while unknown), for a progress bar.
        result: the capture (its hand, or both hands), once it succeeded.
        hand_model: the hand model the capture fitted its shape with (the rig is built from the same one).
        error: why it stopped, once it failed or was cancelled (``CaptureCancelledError``).
    """

    def __init__(self, settings: CaptureSettings, progress: Progress | None = None) -> None:
        self.settings = settings
        self._on_progress = progress
        self.done = 0
        self.total: int | None = None
        self.result: Take | None = None
        self.hand_model: HandModel | None = None
        self.error: Exception | None = None
        self._cancelled = threading.Event()
        self._messages: queue.SimpleQueue[tuple[str, str]] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None

    def run(self) -> None:
        """Load the models and capture, in the calling thread; the outcome goes to ``result`` or ``error``."""
        try:
            models = CaptureModels.load(self.settings)
            self.result = capture_take(
                self.settings,
                report=self._report,
                progress=self._progress,
                should_cancel=self.should_cancel,
                models=models,
            )
            self.hand_model = models.hand_model
        except Exception as error:  # handed to the main thread, which reports or re-raises it
            log.debug("capture of %s stopped: %s", self.settings.input, error)
            self.error = error

    def start(self) -> None:
        """Run in a daemon thread (closing Blender does not wait for it)."""
        self._thread = threading.Thread(target=self.run, name="handmocap-capture", daemon=True)
        self._thread.start()

    @property
    def running(self) -> bool:
        """Whether the thread of ``start()`` is still working."""
        return self._thread is not None and self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> None:
        """Block until the thread of ``start()`` ends (at most ``timeout`` seconds)."""
        if self._thread is not None:
            self._thread.join(timeout)

    def cancel(self) -> None:
        """Ask the capture to stop at the next frame; it then fails with ``CaptureCancelledError``."""
        self._cancelled.set()

    def should_cancel(self) -> bool:
        """``capture_take``'s cancellation check."""
        return self._cancelled.is_set()

    def messages(self) -> list[tuple[str, str]]:
        """The ``(level, message)`` reports received since the last call, oldest first."""
        drained = []
        while not self._messages.empty():
            drained.append(self._messages.get_nowait())
        return drained

    def _report(self, level: str, message: str) -> None:
        self._messages.put((level, message))

    def _progress(self, done: int, total: int | None) -> None:
        self.done, self.total = done, total
        if self._on_progress is not None:
            self._on_progress(done, total)


class ProgressLines:
    """A ``Progress`` that writes ``HandMocap: captured 30/90 frames (12.5 fps)`` lines to ``stream``: on the first
    frame, then at most every ``interval`` seconds, and on the last.

    For Blender without a window, where an operator's reports appear only once it has finished and a capture would
    otherwise say nothing for its whole length.
    """

    def __init__(self, stream: TextIO, interval: float = 2.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.stream, self.interval, self.clock = stream, interval, clock
        self.start: float | None = None
        self.shown: float | None = None

    def __call__(self, done: int, total: int | None) -> None:
        now = self.clock()
        if self.start is None:
            self.start = now
        last = total is not None and done >= total
        if self.shown is not None and now - self.shown < self.interval and not last:
            return
        self.shown = now
        frames = f"{done}/{total}" if total else f"{done}"
        rate = (done - 1) / (now - self.start) if done > 1 and now > self.start else 0.0
        self.stream.write(f"HandMocap: captured {frames} frames" + (f" ({rate:.1f} fps)" if rate else "") + "\n")
        self.stream.flush()
