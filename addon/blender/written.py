"""Whether a ``.blend``, ``.fbx`` or ``.bvh`` file was written whole: its format's ending is there.

Blender's file writer does not always report a full disk (a ``.blend`` save cut short at 60 of 430 kB returned
``FINISHED``), so the headless output checks each file it wrote before renaming it into place. Each format has a
cheap sign of its end: a ``.blend`` ends with its ``ENDB`` block, or, compressed (Blender 5's default), with the
footer of zstd's seekable format; a binary ``.fbx`` with its footer's magic bytes; a ``.bvh`` holds as many motion
lines as its ``Frames:`` line says.
"""

from __future__ import annotations

import os
from pathlib import Path

_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_ZSTD_SEEKABLE_FOOTER = b"\xb1\xea\x92\x8f"  # the seek table's magic number, little-endian, as the file's last bytes
_FBX_HEADER = b"Kaydara FBX Binary  \x00"
_FBX_FOOTER = bytes.fromhex("f85a8c6adef5d97eece90ce3758f290b")
_TAIL_BYTES = 64


def is_whole(path: Path) -> bool:
    """Whether the ``.blend``, ``.fbx`` or ``.bvh`` at ``path`` ends as its format does (other suffixes: True)."""
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return _bvh_is_whole(path)
    with open(path, "rb") as file:
        head = file.read(len(_FBX_HEADER))
        file.seek(max(0, os.fstat(file.fileno()).st_size - _TAIL_BYTES))
        tail = file.read()
    if suffix == ".blend":
        return tail.endswith(_ZSTD_SEEKABLE_FOOTER) if head.startswith(_ZSTD_MAGIC) else b"ENDB" in tail
    if suffix == ".fbx":
        return head.startswith(_FBX_HEADER) and tail.endswith(_FBX_FOOTER)
    return True


def _bvh_is_whole(path: Path) -> bool:
    """``Frames: N``, ``Frame Time: t``, then ``N`` lines of channel values, the last as long as the first."""
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    for number, line in enumerate(lines):
        if line.startswith("Frames:"):
            declared = line.split(":", 1)[1].strip()
            motion = [text for text in lines[number + 2 :] if text.strip()]
            whole = declared.isdigit() and len(motion) == int(declared)
            return whole and (not motion or len(motion[-1].split()) == len(motion[0].split()))
    return False
