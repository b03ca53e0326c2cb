"""A run's chain of ``init_from`` ancestors as one flat list, for the provenance an exported model carries.

A checkpoint's data description nests its source run's whole description under ``initialised_from``
(``training.loop``), and that one nests its own source's: after ten fine-tunes the description repeats the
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

    Each ancestor is ``{"checkpoint": path, "step": steps it ran, "data_differences": {field: its value}}``;
    a description without a source comes back unchanged, and one already flat stays as it is.
    """
    final = {key: value for key, value in data.items() if key != SOURCE_KEY}
    source = data.get(SOURCE_KEY)
    if not isinstance(source, Mapping):
        return dict(data)
    ancestors = []
    while isinstance(source, Mapping):
        ancestor_data = source["data"]
        ancestor_fields = {key: value for key, value in ancestor_data.items() if key != SOURCE_KEY}
        differences = {
            key: ancestor_fields.get(key)
            for key in sorted(final.keys() | ancestor_fields.keys())
            if ancestor_fields.get(key) != final.get(key)
        }
        ancestors.append({"checkpoint": source["checkpoint"], "step": source["step"], "data_differences": differences})
        source = ancestor_data.get(SOURCE_KEY)
    return {**final, SOURCE_KEY: ancestors}
