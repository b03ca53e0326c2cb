"""What an exported model's ``metadata_props`` say of where it came from, without the machine that made it.

``provenance`` gives the provenance fields (``model_contract.PROVENANCE_FIELDS``) of a model trained from this
checkout: the training commit, the data description with its ``init_from`` chain flattened
(``training.runs.lineage``), the configuration and the metrics. A run's description names the folders and
checkpoints it read by this machine's absolute paths (``/home/…/renders/train``, ``/tmp/…/run/checkpoint.pt``);
``without_local_paths`` keeps only their names, a run's ``checkpoint.pt`` with its run folder's
(``run/checkpoint.pt``), so a shipped file names no one's home, work or temporary folders.

``restamp`` rewrites the metadata of a file already exported and nothing else (its graph and weights stay byte for
byte); from the command line it takes the local paths out of exported files::

    python -m training.export.metadata assets/models/detnet.onnx assets/models/iknet.onnx
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

import onnx

from addon.core.atomic import replacing

from ..runs.lineage import flat_lineage
from ..runs.loop import CHECKPOINT_NAME

log = logging.getLogger(__name__)

LOCAL_PATH = re.compile(r"""(?<![^\s"'(\[=,])(?:~[^\s/\\"']*|[A-Za-z]:)?[/\\][^\s/\\"'(),;][^\s"'(),;]*""")
"""An absolute path in text: ``/…``, ``~/…``, ``~user/…`` or ``C:\\…``, at the start of the text or after a space,
quote, bracket, ``=`` or comma (so ``a / b`` and ``skimage/data`` are not paths); it ends at a space, quote,
bracket, comma or semicolon."""


def local_name(path: str) -> str:
    """What of an absolute ``path`` may be shipped: its last name, and for a run's checkpoint its run folder's too."""
    pure = PureWindowsPath(path) if "\\" in path or path[1:2] == ":" else PurePosixPath(path)
    if pure.name == CHECKPOINT_NAME and len(pure.parts) > 2:
        return f"{pure.parent.name}/{pure.name}"
    return pure.name


def without_local_paths(value: Any) -> Any:
    """``value`` (JSON-like: dicts, lists, strings, numbers) with every absolute path in its strings replaced by its
    ``local_name``; dict keys and everything else unchanged."""
    if isinstance(value, str):
        return LOCAL_PATH.sub(lambda match: local_name(match.group(0)), value)
    if isinstance(value, Mapping):
        return {key: without_local_paths(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [without_local_paths(item) for item in value]
    return value


def names_local_path(text: str) -> bool:
    """Whether ``text`` holds an absolute path (``LOCAL_PATH``)."""
    return LOCAL_PATH.search(text) is not None


def training_data(data: Mapping[str, Any]) -> str:
    """The ``training_data`` field: ``data`` with its ``init_from`` chain flat and no local paths, as sorted JSON."""
    return json.dumps(without_local_paths(flat_lineage(data)), sort_keys=True)


def provenance(data: Mapping[str, Any], config: Mapping[str, Any], metrics: Mapping[str, Any]) -> dict[str, str]:
    """The provenance fields (``model_contract.PROVENANCE_FIELDS``) for a model trained from this checkout; none
    names a local path."""
    return {
        "training_commit": _git_commit(),
        "training_data": training_data(data),
        "training_config": json.dumps(without_local_paths(config), sort_keys=True),
        "metrics": json.dumps(without_local_paths(metrics), sort_keys=True),
    }


def path_free_metadata(metadata: Mapping[str, str]) -> dict[str, str]:
    """``metadata`` as ``provenance`` would write it now: ``training_data`` flat (``training_data``) and no local
    path in any value. A value that already qualifies is kept as it is, character for character."""
    result = {}
    for key, value in metadata.items():
        try:
            parsed = json.loads(value)
        except ValueError:
            parsed = None
        if key == "training_data" and isinstance(parsed, dict):
            fresh = training_data(parsed)
            result[key] = value if json.loads(fresh) == parsed else fresh
        elif isinstance(parsed, dict | list):
            cleaned = without_local_paths(parsed)
            result[key] = value if cleaned == parsed else json.dumps(cleaned, sort_keys=True)
        else:
            result[key] = without_local_paths(value)
    return result


def read_metadata(path: Path) -> dict[str, str]:
    """``metadata_props`` of an ONNX file as a dict."""
    return {prop.key: prop.value for prop in onnx.load(path, load_external_data=False).metadata_props}


def restamp(path: Path, metadata: Mapping[str, str]) -> None:
    """Replace the ``metadata_props`` of the ONNX file at ``path`` by ``metadata`` (in its order), atomically.

    Raises:
        ValueError: naming ``path``, if the rewritten file's graph differed from the original's (it never should:
            only the metadata is touched); the original is then left as it was.
    """
    model = onnx.load(path)
    graph = model.graph.SerializeToString()
    onnx.helper.set_model_props(model, dict(metadata))
    with replacing(path) as temporary:
        onnx.save_model(model, temporary)
        if onnx.load(temporary).graph.SerializeToString() != graph:
            raise ValueError(f"{path}: restamping changed the graph; the file is left as it was")


def _git_commit() -> str:
    repository = Path(__file__).resolve().parents[2]  # this file is training/export/metadata.py
    try:
        commit = subprocess.run(
            ["git", "-C", str(repository), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(repository), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return f"{commit}{'+dirty' if dirty else ''}"


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Take the local paths out of exported models' metadata, in place.")
    parser.add_argument("models", type=Path, nargs="+", help="exported .onnx files")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
    for path in args.models:
        if not path.is_file():
            parser.error(f"{path}: no such file")
        metadata = read_metadata(path)
        cleaned = path_free_metadata(metadata)
        changed = [key for key in metadata if cleaned[key] != metadata[key]]
        if changed:
            restamp(path, cleaned)
        log.info("%s: %s", path, f"rewrote {', '.join(changed)}" if changed else "no local paths; left as it was")


if __name__ == "__main__":
    main()
