#!/usr/bin/env bash
# The peer of the evaluations and benchmarks: MediaPipe 0.10.21 in a venv of its own (the product never imports it).
#   scripts/mediapipe_venv.sh [FOLDER]     (default .venv-mediapipe; prints the venv's python)
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${1:-.venv-mediapipe}"
python_bin="${PYTHON:-python3.11}"
[ -x "$venv/bin/python" ] || "$python_bin" -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check "mediapipe==0.10.21" "numpy<2"
echo "$venv/bin/python"
