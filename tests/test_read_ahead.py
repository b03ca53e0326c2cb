"""Frames decoded ahead on a thread (in order, errors where they happened, nothing left running after a stop) and
OpenCV on one thread while a capture runs."""

import threading
from contextlib import closing

import cv2
import pytest

from addon.inference.opencv_threads import opencv_single_threaded
from addon.inference.read_ahead import read_ahead


class Source:
    """An iterator of 0 … count − 1 that records the thread each item is made on and whether it was closed."""

    def __init__(self, count, fail_at=None):
        self.count, self.fail_at = count, fail_at
        self.made, self.threads, self.closed = 0, set(), False

    def __iter__(self):
        return self

    def __next__(self):
        if self.made == self.fail_at:
            raise ValueError(f"item {self.made} is corrupt")
        if self.made >= self.count:
            raise StopIteration
        self.threads.add(threading.current_thread().name)
        self.made += 1
        return self.made - 1

    def close(self):
        self.closed = True


def test_items_come_in_order_from_another_thread_and_the_source_is_closed():
    source = Source(50)
    assert list(read_ahead(source, depth=3)) == list(range(50))
    assert source.threads == {"handmocap-read-ahead"} and source.closed


def test_an_error_of_the_source_is_raised_after_the_items_before_it():
    source = Source(10, fail_at=4)
    seen = []
    with pytest.raises(ValueError, match="item 4 is corrupt"):
        for item in read_ahead(source):
            seen.append(item)
    assert seen == [0, 1, 2, 3] and source.closed


def test_leaving_early_stops_the_producer_within_its_depth_and_closes_the_source():
    source = Source(10_000)
    with closing(read_ahead(source, depth=2)) as items:
        assert [next(items) for _ in range(3)] == [0, 1, 2]
    # Closed: the producer has stopped (joined) after at most the items waiting and the one being made.
    assert source.closed and source.made <= 3 + 2 + 1
    assert not any(thread.name == "handmocap-read-ahead" for thread in threading.enumerate())


def test_opencv_runs_on_one_thread_inside_captures_and_as_before_after_the_last():
    before = cv2.getNumThreads()
    cv2.setNumThreads(3)  # not 1, so that putting it back shows
    try:
        with opencv_single_threaded():
            assert cv2.getNumThreads() == 1
            with opencv_single_threaded():  # a second capture at once, on another thread in a Dask worker
                assert cv2.getNumThreads() == 1
            assert cv2.getNumThreads() == 1  # the first one is still inside
        assert cv2.getNumThreads() == 3
        with pytest.raises(KeyboardInterrupt), opencv_single_threaded():
            raise KeyboardInterrupt
        assert cv2.getNumThreads() == 3
    finally:
        cv2.setNumThreads(before)
