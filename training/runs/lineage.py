"""A run's chain of ``init_from`` ancestors as one flat list, for the provenance an exported model carries.

A checkpoint's data description nests its source run's whole description under ``initialised_from``
(``training.runs.loop``), and that one nests its own source's: after ten fine-tunes the description repeats the
same background licences and augmentation settings ten times over. ``flat_lineage`` keeps the final run's
description whole and lists every ancestor, newest first, by checkpoint, steps and only the fields where its
data differed from the final run's (a field the ancestor did not have reads ``None``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

SOURCE_KEY = "initialised_from"


def flat_lineage(data: Mapping[str, Any]) -> dict[str, Any]:
    """``data`` with its nested ``initialised_from`` chain replaced by a list of ancestors, newest first.

    Each ancestor is ``{"checkpoint": path, "step": steps it ran, "data_differences": {field: its value}}``, with
    ``"optimizer_carried": True`` when the run after it also took its optimiser state (``training.runs.loop``);
    a description without a source comes back unchanged, and one already flat stays as it is. A source whose
    own description is already flat (a run started from an exported model, ``training.export.onnx_import``) has its
    listed ancestors appended, their differences restated against ``data``.
    """
    final = _fields(data)
    source = data.get(SOURCE_KEY)
    if not isinstance(source, Mapping):
        return dict(data)
    ancestors = []
    while isinstance(source, Mapping):
        fields = _fields(source["data"])
        ancestors.append(_ancestor(source, fields, final))
        source = source["data"].get(SOURCE_KEY)
    for listed in source or []:
        restored = {**fields, **listed["data_differences"]}
        listed_fields = {key: value for key, value in restored.items() if value is not None}
        ancestors.append(_ancestor(listed, listed_fields, final))
    return {**final, SOURCE_KEY: ancestors}


def _fields(data: Mapping[str, Any]) -> dict[str, Any]:
    return {key: value for key, value in data.items() if key != SOURCE_KEY}


def _ancestor(source: Mapping[str, Any], fields: Mapping[str, Any], final: Mapping[str, Any]) -> dict[str, Any]:
    """The flat entry of ``source`` (a nested source or an already flat ancestor) with ``fields`` as its data."""
    differences = {
        key: fields.get(key) for key in sorted(final.keys() | fields.keys()) if fields.get(key) != final.get(key)
    }
    ancestor = {"checkpoint": source["checkpoint"], "step": source["step"], "data_differences": differences}
    if source.get("optimizer_carried"):
        ancestor["optimizer_carried"] = True
    return ancestor
