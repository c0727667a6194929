#!/usr/bin/env bash
# Download the wheels that scripts/gpu_check.sh installs on a GPU machine without a package registry: every
# pin of requirements.lock (torch with its CUDA libraries included) plus pip, setuptools and wheel.
#   bash scripts/gpu_wheels.sh [DEST]          # DEST defaults to ./wheels; about 4 GB
# Wheels are for this Python and platform; for another, set PYTHON_VERSION (e.g. 3.11) and PLATFORM
# (default manylinux_2_28_x86_64), which makes pip take binary wheels only.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DEST="${1:-$REPO/wheels}"
PY="${PY:-$REPO/.venv/bin/python}"
[ -x "$PY" ] || PY=python3
args=(--dest "$DEST" -r "$REPO/requirements.lock" pip "setuptools>=77" wheel)
if [ -n "${PYTHON_VERSION:-}" ]; then
    args+=(--only-binary=:all: --python-version "$PYTHON_VERSION" --platform "${PLATFORM:-manylinux_2_28_x86_64}")
fi
mkdir -p "$DEST"
"$PY" -m pip download "${args[@]}"
echo "gpu_wheels: $(ls "$DEST" | wc -l) files in $DEST; bring it beside the code and run scripts/gpu_check.sh"
