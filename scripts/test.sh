#!/usr/bin/env bash
# Set up the test environment and run every check: ruff (lint + format), the plain tests, and the
# tests inside Blender (bpy). Extra arguments go to both pytest runs (e.g. -k rotations).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh test blender training inference
.venv/bin/ruff check .
.venv/bin/ruff format --check .

filters=$#
run_pytest() {
  local status=0
  .venv/bin/python -m pytest "$@" || status=$?
  # pytest exits 5 when it ran no test: a broken suite, unless the caller's own filter deselected them all.
  if [ "$status" -eq 5 ]; then
    if [ "$filters" -gt 0 ]; then return 0; fi
    echo "test: pytest collected no tests in $1" >&2
  fi
  return "$status"
}

run_pytest tests "$@"
# bpy runs in its own process: it owns global state (the open .blend, the user folder).
run_pytest blender_tests "$@"
