import numpy as np
import pytest

from addon.inference import frame_rows
from addon.inference.frame_rows import FrameRows


def test_rows_come_back_in_order_across_blocks_and_the_buffer_empties():
    rows = FrameRows((21, 2))
    count = 2 * frame_rows.BLOCK_ROWS + 5
    expected = np.arange(count * 42, dtype=np.float64).reshape(count, 21, 2) / 7.0
    for row in expected:
        rows.append(row)
    assert len(rows) == count
    assert np.isclose(rows.mean(), expected.mean(), rtol=1e-6)
    taken = rows.take()
    assert taken.shape == (count, 21, 2) and taken.dtype == np.float32
    assert np.array_equal(taken, expected.astype(np.float32))
    assert len(rows) == 0 and rows.take().shape == (0, 21, 2) and rows.mean() == 0.0


def test_one_block_holds_only_the_rows_appended():
    rows = FrameRows((3,), dtype=np.int64)
    for k in range(4):
        rows.append(np.full(3, k))
    taken = rows.take()
    assert taken.shape == (4, 3) and np.array_equal(taken[:, 0], np.arange(4))


def test_a_row_of_another_shape_is_refused():
    rows = FrameRows((21,))
    with pytest.raises(ValueError, match=r"\(21, 2\)"):
        rows.append(np.zeros((21, 2)))
    assert len(rows) == 0


def test_the_last_rows_are_taken_back_across_a_block_boundary(monkeypatch):
    monkeypatch.setattr(frame_rows, "BLOCK_ROWS", 4)
    rows = FrameRows((2,), dtype=np.float64)
    for k in range(10):
        rows.append(np.full(2, float(k)))
    rows.drop_last(5)
    assert len(rows) == 5 and np.isclose(rows.mean(), 2.0)
    rows.append(np.full(2, 9.0))
    assert np.array_equal(rows.take()[:, 0], [0, 1, 2, 3, 4, 9])
    rows.drop_last(3)
    assert len(rows) == 0 and rows.take().shape == (0, 2)


def test_the_last_rows_are_filled_across_a_block_boundary_and_the_rest_kept(monkeypatch):
    monkeypatch.setattr(frame_rows, "BLOCK_ROWS", 4)
    rows = FrameRows((2,), dtype=np.float64)
    for k in range(10):
        rows.append(np.full(2, float(k + 1)))
    rows.fill_last(0, -1.0)
    rows.fill_last(7, 0.0)
    assert np.array_equal(rows.take()[:, 1], [1, 2, 3, 0, 0, 0, 0, 0, 0, 0])
    rows.append(np.ones(2))
    rows.fill_last(5, 0.0)  # more than there are: all of them
    assert np.array_equal(rows.take(), np.zeros((1, 2)))
