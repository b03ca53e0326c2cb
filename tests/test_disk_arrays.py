import re
import tempfile
from pathlib import Path

import numpy as np
import pytest

from addon.core import frame_blocks
from addon.core.disk_arrays import disk_array, release
from addon.core.frame_blocks import gathered

STATUS = Path("/proc/self/status")


def resident_mb() -> float:
    return int(re.search(r"VmRSS:\s+(\d+)", STATUS.read_text()).group(1)) / 1024.0


def test_an_array_on_disk_starts_at_zero_and_keeps_what_is_written_after_its_pages_are_released():
    values = disk_array((300, 21, 4))
    assert values.dtype == np.float64 and values.shape == (300, 21, 4) and not values.any()
    expected = np.random.default_rng(0).normal(size=values.shape)
    values[:] = expected
    release(values[10:20])  # a view releases its whole mapping
    assert np.array_equal(values, expected)
    release(values)
    values[5] += 1.0
    release(values)
    assert np.array_equal(values[5], expected[5] + 1.0) and np.array_equal(values[6:], expected[6:])


@pytest.mark.skipif(not STATUS.exists(), reason="reads the process's resident memory from /proc")
def test_released_pages_leave_the_process_resident_memory():
    values = disk_array((64, 1 << 17))  # 64 MB
    before = resident_mb()
    values[:] = 1.0
    filled = resident_mb()
    release(values)
    released = resident_mb()
    assert filled - before > 60.0 and filled - released > 60.0
    assert values.sum() == values.size  # read back from the file


def test_an_array_the_temporary_folder_cannot_hold_is_kept_in_memory(monkeypatch, tmp_path, caplog):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "gone"))
    values = disk_array((5, 21))
    values[2] = 1.0
    assert values.sum() == 21.0 and "gone: no room" in caplog.text
    release(values, np.ones(3))  # nothing to release: left as they are
    assert values.sum() == 21.0
    empty = disk_array((0, 21))
    assert empty.shape == (0, 21)


def test_rows_gathered_onto_disk_block_by_block_equal_fancy_indexing(monkeypatch):
    monkeypatch.setattr(frame_blocks, "BLOCK_FRAMES", 4)
    values = np.random.default_rng(1).normal(size=(11, 21, 2)).astype(np.float32)
    rows = np.array([0, 0, 3, 2, 10, 10, 10, 5, 6, 7])
    assert np.array_equal(gathered(values, rows), values[rows])
    widened = gathered(values, rows, np.float64)
    assert widened.dtype == np.float64 and np.array_equal(widened, values[rows].astype(np.float64))
