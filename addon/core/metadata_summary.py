"""An ONNX model's ``metadata_props`` in lines that fit a screen, for ``handmocap info MODEL.onnx`` (no onnx needed).

Each field starts a line, ``  key  value``, and no line is wider than ``LINE_WIDTH`` characters. A value too long
for its line is summarised: plain text is wrapped (after spaces and commas) over at most ``TEXT_LINES`` lines, a
JSON object is listed by its entries (a number or a short string shown, a nested object or list by its size:
``augment {18}``, ``dirs [2]``), and a value cut short says how long it is whole. ``full=True`` prints every value
whole instead: plain text on its line, a long JSON value indented over as many lines as it takes.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from typing import Any

LINE_WIDTH = 120
"""The widest line of a summary, in characters (indentation, key and value)."""
TEXT_LINES = 3
"""The most lines a plain-text value is wrapped over in a summary."""
SHORT_TEXT = 24
"""The longest string an entry of a summarised JSON object shows whole, in characters."""


def metadata_lines(metadata: Mapping[str, str], full: bool = False) -> tuple[list[str], int]:
    """The lines describing ``metadata`` (sorted by key) and how many of its values they cut short (0 when
    ``full``)."""
    width = max((len(key) for key in metadata), default=0)
    indent = " " * (2 + width + 2)
    room = LINE_WIDTH - len(indent)
    lines: list[str] = []
    cut = 0
    for key, value in sorted(metadata.items()):
        parsed = _json_container(value)
        if len(value) <= room or (full and parsed is None):
            shown, whole = [value], True
        elif full:
            shown, whole = ["", *json.dumps(parsed, indent=2, ensure_ascii=False).splitlines()], True
        elif parsed is None:
            shown, whole = _wrap(value, room)
        else:
            length = f" ({len(value):,} characters)"
            shown, whole = [_entries(parsed, room - len(length)) + length], False
        cut += not whole
        lines += [f"  {key:<{width}}  {shown[0]}".rstrip(), *(indent + line for line in shown[1:])]
    return lines, cut


def _wrap(text: str, room: int) -> tuple[list[str], bool]:
    """``text`` over lines of at most ``room`` characters, broken after spaces and commas (a longer word is cut),
    and whether it is whole: past ``TEXT_LINES`` lines the last one ends with `` … (N characters)`` instead."""
    tokens = [
        piece[start : start + room]
        for piece in re.findall(r"[^ ,]*[ ,]*", text)
        for start in range(0, len(piece), room)
    ]
    lines = [""]
    for token in tokens:
        if lines[-1] and len(lines[-1]) + len(token.rstrip()) > room:
            lines.append("")
        lines[-1] += token
    lines = [line.rstrip() for line in lines]
    if len(lines) <= TEXT_LINES:
        return lines, True
    ending = f" … ({len(text):,} characters)"
    return [*lines[: TEXT_LINES - 1], lines[TEXT_LINES - 1][: room - len(ending)] + ending], False


def _json_container(value: str) -> dict | list | None:
    """``value`` parsed, when it is a JSON object or list."""
    try:
        parsed = json.loads(value)
    except ValueError:
        return None
    return parsed if isinstance(parsed, dict | list) else None


def _entries(container: dict | list, room: int) -> str:
    """``container``'s entries in at most ``room`` characters: ``{a 1, b {3}, c [2], …}``, or ``[7 items]``."""
    if isinstance(container, list):
        return f"[{len(container)} items]"
    shown = ""
    for number, (key, item) in enumerate(container.items()):
        candidate = f"{shown}, {key} {_brief(item)}" if shown else f"{key} {_brief(item)}"
        closing = ", …}" if number + 1 < len(container) else "}"
        if 1 + len(candidate) + len(closing) > room:
            return f"{{{shown}, …}}" if shown else f"{{{len(container)} entries}}"
        shown = candidate
    return f"{{{shown}}}"


def _brief(item: Any) -> str:
    """One entry's value: a number or a short string as it is, a longer string cut, an object or list by its size."""
    if isinstance(item, dict):
        return f"{{{len(item)}}}"
    if isinstance(item, list):
        return f"[{len(item)}]"
    if isinstance(item, float):
        return f"{item:.4g}"
    if isinstance(item, str):
        return item if len(item) <= SHORT_TEXT else item[: SHORT_TEXT - 1] + "…"
    return json.dumps(item)
