#!/usr/bin/env bash
# Set up the test environments and run every check: ruff (lint + format), the plain tests, and the tests
# inside Blender (bpy) under both supported lines: bpy 5.0.1 in .venv and bpy 4.5 LTS in .venv-bpy45.
# Extra arguments go to every pytest run (e.g. -k rotations).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh test blender training inference batch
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
