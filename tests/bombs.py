"""Small files that declare huge contents, built on the fly for the hostile-input corpus.

Each stands for a case of the reliability audit (issue 40): images whose header declares more pixels than the
frame limit (PNGs whose zeros really decode to gigabytes, a JPEG whose few bytes decoders pad to its declared size),
MANO pickles that declare giant arrays or CSC matrices, hold shared-reference lists or hash bombs, and capture
``.npz`` files with a member that inflates far beyond its compressed size or declares 80 GB.
"""

from __future__ import annotations

import pickle
import struct
import zipfile
import zlib
from pathlib import Path

import cv2
import numpy as np
from scipy import sparse

from tests.synthetic_mano import write_synthetic_mano_pickle

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_ROWS_PER_BLOCK = 256


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def blank_png(path: Path, width: int, height: int, channels: int = 1) -> Path:
    """An 8-bit black PNG of ``width × height`` (grey, grey-alpha, RGB or RGBA by ``channels``) that really decodes
    to that size, in a few megabytes, built in well under a second.

    Deflate blocks that follow a full flush do not refer back, so the compressed block of ``_ROWS_PER_BLOCK`` zero
    rows repeats byte for byte: it is compressed twice and repeated; the zlib trailer (Adler-32 of zeros: A = 1,
    B = length mod 65521) is written directly.
    """
    colour = {1: 0, 2: 4, 3: 2, 4: 6}[channels]
    row = 1 + width * channels  # the filter byte (0: none), then the samples
    compressor = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = b"\0" * (row * _ROWS_PER_BLOCK)
    first = compressor.compress(block) + compressor.flush(zlib.Z_FULL_FLUSH)
    repeated = compressor.compress(block) + compressor.flush(zlib.Z_FULL_FLUSH)
    blocks, rest = divmod(height, _ROWS_PER_BLOCK)
    tail = compressor.compress(b"\0" * (row * rest)) + compressor.flush(zlib.Z_FINISH)
    total = row * height
    stream = b"\x78\xda" + first + repeated * (blocks - 1) + tail + struct.pack(">I", (total % 65521) << 16 | 1)
    header = struct.pack(">IIBBBBB", width, height, 8, colour, 0, 0, 0)
    path.write_bytes(
        _PNG_SIGNATURE + _png_chunk(b"IHDR", header) + _png_chunk(b"IDAT", stream) + _png_chunk(b"IEND", b"")
    )
    return path


def declared_jpeg(path: Path, width: int, height: int) -> Path:
    """A 16 × 16 JPEG whose frame header says ``width × height``: decoders allocate the declared image and pad what
    the data does not cover."""
    ok, data = cv2.imencode(".jpg", np.full((16, 16, 3), 90, np.uint8))
    assert ok
    jpeg = bytearray(data.tobytes())
    sof = jpeg.index(b"\xff\xc0")
    jpeg[sof + 5 : sof + 9] = struct.pack(">HH", height, width)
    path.write_bytes(bytes(jpeg))
    return path


def declared_tiff(path: Path, width: int, height: int) -> Path:
    """A 16 × 16 TIFF whose first directory says ``width × height`` (its ImageWidth and ImageLength entries)."""
    ok, data = cv2.imencode(".tif", np.zeros((16, 16), np.uint8))
    assert ok
    tiff = bytearray(data.tobytes())
    assert tiff[:4] == b"II*\x00"
    offset = struct.unpack("<I", tiff[4:8])[0]
    for entry in range(struct.unpack("<H", tiff[offset : offset + 2])[0]):
        start = offset + 2 + 12 * entry
        tag = struct.unpack("<H", tiff[start : start + 2])[0]
        if tag in (256, 257):
            tiff[start + 2 : start + 12] = struct.pack("<HII", 4, 1, width if tag == 256 else height)
    path.write_bytes(bytes(tiff))
    return path


def mano_model(folder: Path) -> dict[str, object]:
    """A valid MANO model's values (dense arrays, the sparse regressor as scipy holds it), to spoil one at a time."""
    dense = write_synthetic_mano_pickle(folder / "synthetic_source.pkl", np.random.default_rng(5))
    (folder / "synthetic_source.pkl").unlink()
    model: dict[str, object] = {key: value for key, value in dense.items() if key not in ("bs_style", "bs_type")}
    model["J_regressor"] = sparse.csc_matrix(dense["J_regressor"])
    return model


def reconstructor_bomb(path: Path) -> Path:
    """About 100 bytes: ``{"v_template": copy_reg._reconstructor(numpy.ndarray, numpy.ndarray, (100000, 100000))}``,
    that is ``ndarray.__new__(ndarray, (100000, 100000))``: an 80 GB float64 array."""
    path.write_bytes(
        b"\x80\x02}X\n\x00\x00\x00v_templateccopy_reg\n_reconstructor\ncnumpy\nndarray\ncnumpy\nndarray\n"
        b"J\xa0\x86\x01\x00J\xa0\x86\x01\x00\x86\x87Rs."
    )
    return path


def declared_array_bomb(path: Path) -> Path:
    """A model whose ``v_template`` is ``_reconstruct(ndarray, (400000000,), 'd')`` with no state: 3.2 GB."""
    body = (
        b"\x80\x02}q\x00X\n\x00\x00\x00v_templateq\x01cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\n"
        b"J\x00\x84\xd7\x17\x85U\x01d\x87Rs."
    )
    path.write_bytes(body)
    return path


def csc_bomb(path: Path, folder: Path) -> Path:
    """A valid model but for ``J_regressor``: a CSC matrix whose state declares 2,000,000 × 500,000 (8 TB dense)."""
    model = mano_model(folder)
    model["J_regressor"]._shape = (2_000_000, 500_000)  # its pickled state; scipy's constructor would refuse it
    path.write_bytes(pickle.dumps(model, protocol=2))
    return path


def shared_list_bomb(path: Path, folder: Path, depth: int = 30) -> Path:
    """A valid model plus ``hands_coeffs`` as a list that holds one list twice, that one another twice, ``depth``
    deep: a few hundred bytes standing for 2^(depth + 1) numbers (2 147 483 648, 16 GB as float64, by default)."""
    model = mano_model(folder)
    nested: list = [0.0, 0.0]
    for _ in range(depth):
        nested = [nested, nested]
    model["hands_coeffs"] = nested
    path.write_bytes(pickle.dumps(model, protocol=2))
    return path


def hash_bomb(path: Path, depth: int = 64) -> Path:
    """A dict whose key is a tuple holding one tuple twice, that one another twice, ``depth`` deep: hashing it
    visits 2^depth tuples."""
    key: tuple = (0, 0)
    for _ in range(depth):
        key = (key, key)
    # Written opcode by opcode around the pickled key: building the dict here would hash it.
    path.write_bytes(b"\x80\x02}" + pickle.dumps(key, protocol=2)[2:-1] + b"K\x01s.")
    return path


def memo_bomb(path: Path) -> Path:
    """A memo entry at index 2³¹ − 1: the C unpickler grows its memo table to that size first."""
    path.write_bytes(b"\x80\x02}r\xff\xff\xff\x7f.")
    return path


def nan_mano(path: Path, folder: Path) -> Path:
    """A valid model but for one NaN in ``v_template``."""
    model = mano_model(folder)
    template = np.array(model["v_template"])
    template[10, 1] = np.nan
    model["v_template"] = template
    path.write_bytes(pickle.dumps(model, protocol=2))
    return path


def npz_with_zeros_member(source: Path, path: Path, name: str, size: int) -> Path:
    """``source``'s members plus ``name.npy``, ``size`` bytes of zeros deflated (about size / 1000 on disk)."""
    with zipfile.ZipFile(source) as original, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as out:
        for info in original.infolist():
            out.writestr(info, original.read(info))
        with out.open(f"{name}.npy", "w", force_zip64=True) as member:
            count = size // 8
            np.lib.format.write_array_header_1_0(member, {"descr": "<f8", "fortran_order": False, "shape": (count,)})
            chunk = b"\0" * (8 << 20)
            for start in range(0, count * 8, len(chunk)):
                member.write(chunk[: min(len(chunk), count * 8 - start)])
    return path


def npz_with_declared_member(source: Path, path: Path, name: str, shape: tuple[int, ...]) -> Path:
    """``source``'s members with ``name.npy`` replaced by a header declaring ``shape`` float64, and no data."""
    with zipfile.ZipFile(source) as original, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as out:
        for info in original.infolist():
            if info.filename != f"{name}.npy":
                out.writestr(info, original.read(info))
        with out.open(f"{name}.npy", "w") as member:
            np.lib.format.write_array_header_1_0(member, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return path
