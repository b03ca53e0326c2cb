"""Run folders live outside the repository: checkpoints are never committed."""

from __future__ import annotations

from pathlib import Path

_REPOSITORY = Path(__file__).resolve().parents[2]
"""The checkout: this file is ``training/runs/run_dirs.py`` in it."""


def outside_repository(run_dir: Path) -> Path:
    """``run_dir`` resolved, or ``ValueError`` if it lies inside this checkout."""
    resolved = run_dir.expanduser().resolve()
    if resolved == _REPOSITORY or _REPOSITORY in resolved.parents:
        raise ValueError(f"run folder {run_dir} is inside the repository {_REPOSITORY}; put checkpoints elsewhere")
    return resolved
