#!/usr/bin/env bash
# Set up the test environments and run every check: ruff (lint + format), the plain tests, and the tests
# inside Blender (bpy) under the supported lines: bpy 5.0.1 in .venv, bpy 4.5 LTS in .venv-bpy45 and, where a
# Python 3.13 is found (PYTHON313, python3.13, or pyenv's), bpy 5.1 (which embeds Python 3.13) in .venv-bpy51.
# Extra arguments go to every pytest run (e.g. -k rotations).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh test blender training inference batch tflite-reference
VENV=.venv-bpy45 REQUIREMENTS="bpy==4.5.*" bash scripts/setup.sh test inference
.venv/bin/ruff check .
.venv/bin/ruff format --check .

filters=$#
# run_pytest PYTHON FOLDER [ARGS ...]. Each run has a time limit: bpy 4.5 hangs at exit while a Python
# operator class is still registered, and a test that failed to unregister one must not stall CI.
run_pytest() {
  local python=$1 folder=$2 status=0
  shift
  timeout 1200 "$python" -m pytest "$@" || status=$?
  # pytest exits 5 when it ran no test: a broken suite, unless the caller's own filter deselected them all.
  if [ "$status" -eq 5 ]; then
    if [ "$filters" -gt 0 ]; then return 0; fi
    echo "test: pytest collected no tests in $folder" >&2
  fi
  return "$status"
}

run_pytest .venv/bin/python tests "$@"
# bpy runs in its own process: it owns global state (the open .blend, the user folder).
run_pytest .venv/bin/python blender_tests "$@"
run_pytest .venv-bpy45/bin/python blender_tests "$@"
# Blender 5.1's line: its own Python, so the package is not installed (pytest finds the checkout on its path);
# the requirements are those of the test and inference extras that blender_tests use, under bpy 5.1's numpy<2.
python313=""
for candidate in "${PYTHON313:-}" python3.13 "$(pyenv root 2>/dev/null)"/versions/3.13*/bin/python3.13; do
  if [ -n "$candidate" ] && "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 13))' >/dev/null 2>&1
  then python313=$candidate; break; fi
done
if [ -n "$python313" ]; then
  [ -x .venv-bpy51/bin/python ] || "$python313" -m venv .venv-bpy51
  .venv-bpy51/bin/python -m pip install --quiet --disable-pip-version-check "bpy==5.1.*" "numpy<2" "pytest>=8" \
    "onnxruntime>=1.17" "opencv-contrib-python-headless==4.11.0.86"
  run_pytest .venv-bpy51/bin/python blender_tests "$@"
else
  echo "test: no Python 3.13 here (set PYTHON313), so Blender 5.1's line (bpy 5.1) is not tested" >&2
fi
