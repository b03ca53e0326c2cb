"""An iterator's items made ahead on a background thread: the next frame decodes while DetNet reads this one.

OpenCV and onnxruntime release the GIL while they work, so a video's decoding overlaps the inference of the frame
before it. ``read_ahead`` keeps at most ``depth`` items waiting; the consumer gets them in order, an exception the
producer raised is raised again at the item it would have given, and leaving the loop early (a break, an error, a
cancel) stops the producer and closes the source iterator on its own thread before ``read_ahead`` returns.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Generator, Iterator
from typing import TypeVar

Item = TypeVar("Item")

_POLL_SECONDS = 0.05
"""How often a producer waiting on a full queue looks whether the consumer has gone."""


def read_ahead(items: Iterator[Item], depth: int = 2) -> Generator[Item, None, None]:
    """``items`` in order, up to ``depth`` of them made ahead on a thread of their own (module docstring)."""
    waiting: queue.Queue[tuple[str, object]] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(kind: str, value: object) -> bool:
        while not stop.is_set():
            try:
                waiting.put((kind, value), timeout=_POLL_SECONDS)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put("item", item):
                    return
            put("end", None)
        except BaseException as error:  # handed to the consumer, which raises it where the item would have been
            put("error", error)
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()

    producer = threading.Thread(target=produce, name="handmocap-read-ahead", daemon=True)
    producer.start()
    try:
        while True:
            kind, value = waiting.get()
            if kind == "end":
                return
            if kind == "error":
                raise value  # type: ignore[misc]
            yield value  # type: ignore[misc]
    finally:
        stop.set()
        producer.join()
