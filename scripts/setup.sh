#!/usr/bin/env bash
# Create (or reuse) a virtual environment inside the checkout and install handmocap into it.
#   scripts/setup.sh            the command line and its runtime dependencies, in .venv
#   scripts/setup.sh test       + what the test command needs (pytest, scipy, ruff)
# Extras are those of pyproject.toml; several may be given: scripts/setup.sh test training
# Two variables select a second environment, e.g. the Blender 4.5 LTS one of scripts/test.sh:
#   VENV=.venv-bpy45 REQUIREMENTS="bpy==4.5.*" scripts/setup.sh test inference
#   VENV          the environment's folder, relative to the checkout (default .venv)
#   REQUIREMENTS  extra requirement specifiers, space-separated, installed in the same pip call
set -euo pipefail
cd "$(dirname "$0")/.."

venv="${VENV:-.venv}"
read -r -a requirements <<<"${REQUIREMENTS:-}"

python_bin="${PYTHON:-}"
if [ -z "$python_bin" ]; then
  for candidate in python3.11 python3; do
    if command -v "$candidate" >/dev/null 2>&1; then python_bin="$candidate"; break; fi
  done
fi
if ! "$python_bin" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
  echo "setup: handmocap needs Python 3.11 (found: $("$python_bin" --version 2>&1)); set PYTHON=/path/to/python3.11" >&2
  exit 1
fi

if [ ! -x "$venv/bin/python" ]; then
  "$python_bin" -m venv "$venv"
fi

extras=$(IFS=,; echo "$*")
target="."
[ -n "$extras" ] && target=".[$extras]"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e "$target" "${requirements[@]}"
