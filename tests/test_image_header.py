"""The frame size read from image headers, on files OpenCV writes, and headers edited to declare other sizes."""

import io
import struct

import cv2
import numpy as np
import pytest

from addon.inference.image_header import declared_size


def encoded(suffix, image):
    ok, data = cv2.imencode(suffix, image)
    assert ok
    return data.tobytes()


@pytest.mark.parametrize(
    ("suffix", "shape", "dtype"),
    [
        (".png", (37, 53), np.uint8),
        (".png", (37, 53, 4), np.uint16),
        (".jpg", (37, 53), np.uint8),
        (".jpg", (37, 53, 3), np.uint8),
        (".tif", (37, 53, 3), np.uint8),
        (".tif", (37, 53, 4), np.uint16),
    ],
)
def test_sizes_of_files_opencv_writes(suffix, shape, dtype):
    image = np.random.default_rng(0).integers(0, 200, shape).astype(dtype)
    assert declared_size(io.BytesIO(encoded(suffix, image))) == (53, 37)


def test_a_jpeg_whose_frame_marker_follows_large_segments():
    data = encoded(".jpg", np.zeros((20, 30, 3), np.uint8))
    comment = b"\xff\xfe" + struct.pack(">H", 60_002) + b"x" * 60_000  # a COM segment before the frame marker
    assert declared_size(io.BytesIO(data[:2] + comment + data[2:])) == (30, 20)


def test_edited_headers_declare_what_they_say():
    png = bytearray(encoded(".png", np.zeros((4, 4), np.uint8)))
    png[16:24] = struct.pack(">II", 25_000, 24_000)
    assert declared_size(io.BytesIO(bytes(png))) == (25_000, 24_000)
    jpeg = bytearray(encoded(".jpg", np.zeros((16, 16, 3), np.uint8)))
    sof = jpeg.index(b"\xff\xc0")
    jpeg[sof + 5 : sof + 9] = struct.pack(">HH", 30_000, 31_000)
    assert declared_size(io.BytesIO(bytes(jpeg))) == (31_000, 30_000)


def test_other_formats_and_cut_headers_are_not_guessed():
    assert declared_size(io.BytesIO(encoded(".bmp", np.zeros((5, 6), np.uint8)))) is None
    assert declared_size(io.BytesIO(b"")) is None
    assert declared_size(io.BytesIO(encoded(".png", np.zeros((5, 6), np.uint8))[:20])) is None
    assert declared_size(io.BytesIO(encoded(".jpg", np.zeros((5, 6), np.uint8))[:30])) is None
    assert declared_size(io.BytesIO(encoded(".tif", np.zeros((5, 6), np.uint8))[:10])) is None
