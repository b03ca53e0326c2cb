"""The frame size an image file declares, read from its header before anything is decoded (no OpenCV).

A PNG of a few megabytes can declare 25,000 × 25,000 pixels, and OpenCV allocates the whole image before it
decodes the first row; reading the size first lets the frame source refuse such a file with a few kilobytes read.
Parsed here: PNG (IHDR), JPEG (the first SOF marker), TIFF and BigTIFF (the first directory's width and length),
the formats of ``frame_source.IMAGE_SUFFIXES``, recognised by their signature whatever the file's suffix. Other
formats OpenCV reads are held by ``OPENCV_IO_MAX_IMAGE_PIXELS``, which ``addon.inference`` sets before OpenCV is
imported.
"""

from __future__ import annotations

import struct
from typing import BinaryIO

MAX_PIXELS = 40_000_000
"""Largest frame accepted, width × height (8K UHD, 7680 × 4320, is 33 MP). Larger frames are declined:
a hand crop is 128 × 128, and one such frame alone would take over 100 MB as RGB."""

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}  # not DHT, JPG (reserved), DAC
_JPEG_STANDALONE = frozenset(range(0xD0, 0xDA)) | {0x01}  # RSTn, SOI, EOI, TEM: no length field
_TIFF_WIDTH, _TIFF_LENGTH = 256, 257
_TIFF_FORMATS = {3: "H", 4: "I", 16: "Q"}  # SHORT, LONG, LONG8: the types a width or length is stored as
_MAX_JPEG_MARKERS = 1000


def declared_size(file: BinaryIO) -> tuple[int, int] | None:
    """``(width, height)`` in pixels that the image at the start of ``file`` declares, or ``None`` when its format is
    not one parsed here or its header is cut short (the decoder then says what is wrong). Reads a few kilobytes."""
    start = file.read(16)
    file.seek(0)
    if start.startswith(_PNG_SIGNATURE):
        return _png_size(file)
    if start.startswith(b"\xff\xd8"):
        return _jpeg_size(file)
    if start[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return _tiff_size(file)
    return None


def _png_size(file: BinaryIO) -> tuple[int, int] | None:
    """The IHDR chunk, which the format puts first: width and height as big-endian 32-bit numbers."""
    header = file.read(24)
    if len(header) < 24 or header[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", header[16:24])
    return width, height


def _jpeg_size(file: BinaryIO) -> tuple[int, int] | None:
    """The first start-of-frame marker: precision, then height and width as big-endian 16-bit numbers."""
    file.seek(2)
    for _ in range(_MAX_JPEG_MARKERS):
        marker = file.read(2)
        while len(marker) == 2 and marker[1] == 0xFF:  # fill bytes before a marker
            marker = marker[1:] + file.read(1)
        if len(marker) < 2 or marker[0] != 0xFF:
            return None
        if marker[1] in _JPEG_STANDALONE:
            continue
        length = file.read(2)
        if len(length) < 2:
            return None
        if marker[1] in _JPEG_SOF:
            frame = file.read(5)
            if len(frame) < 5:
                return None
            height, width = struct.unpack(">HH", frame[1:5])
            return width, height
        file.seek(struct.unpack(">H", length)[0] - 2, 1)
    return None


def _tiff_size(file: BinaryIO) -> tuple[int, int] | None:
    """ImageWidth and ImageLength of the first directory (classic TIFF: 12-byte entries; BigTIFF: 20-byte ones)."""
    header = file.read(16)
    order = "<" if header[:2] == b"II" else ">"
    big = header[2:4] in (b"+\x00", b"\x00+")
    offset = struct.unpack(order + ("Q" if big else "I"), header[8:16] if big else header[4:8])[0]
    file.seek(offset)
    count_bytes = file.read(8 if big else 2)
    if len(count_bytes) < (8 if big else 2):
        return None
    count = struct.unpack(order + ("Q" if big else "H"), count_bytes)[0]
    entry_size = 20 if big else 12
    entries = file.read(entry_size * min(count, 4096))
    found: dict[int, int] = {}
    for start in range(0, len(entries) - entry_size + 1, entry_size):
        tag, kind = struct.unpack(order + "HH", entries[start : start + 4])
        if tag in (_TIFF_WIDTH, _TIFF_LENGTH) and kind in _TIFF_FORMATS:
            value = entries[start + (12 if big else 8) : start + entry_size]
            found[tag] = struct.unpack(order + _TIFF_FORMATS[kind], value[: struct.calcsize(_TIFF_FORMATS[kind])])[0]
    if _TIFF_WIDTH not in found or _TIFF_LENGTH not in found:
        return None
    return found[_TIFF_WIDTH], found[_TIFF_LENGTH]
