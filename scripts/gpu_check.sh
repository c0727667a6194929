#!/usr/bin/env bash
# The GPU check in one command of at most 10 minutes (GPU_CHECK_LIMIT_S, default 590), on a machine with Python
# and the NVIDIA driver that reaches no package registry. Without a working .venv it makes one from the wheels
# that scripts/gpu_wheels.sh downloaded (OPDSYNTH_WHEELS, default ./wheels), with --no-index; the install time
# counts against the limit. Then scripts/gpu_check.py runs every step and writes one JSON (default
# out/gpu_check.json). Arguments go to gpu_check.py, e.g. `--device cpu --tiny` (the suite's dry run) or
# `--only render_none,train_amp` (a rerun of some steps).
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
LIMIT_S="${GPU_CHECK_LIMIT_S:-590}"
WHEELS="${OPDSYNTH_WHEELS:-$REPO/wheels}"
PY="${PY:-python3}"
VENV="${OPDSYNTH_VENV:-$REPO/.venv}"
start=$SECONDS
if ! "$VENV/bin/python" -c "import opdsynth_cli, sapien, torch" >/dev/null 2>&1; then
    if [ ! -d "$WHEELS" ]; then
        echo "gpu_check: no working .venv and no wheels folder $WHEELS: run scripts/gpu_wheels.sh where a" \
            "package registry is reachable and bring the folder here (or set OPDSYNTH_WHEELS)" >&2
        exit 2
    fi
    echo "gpu_check: installing $VENV from $WHEELS (--no-index)" >&2
    "$PY" -m venv "$VENV"
    "$VENV/bin/pip" install -q --no-index --find-links "$WHEELS" --upgrade pip "setuptools>=77" wheel
    "$VENV/bin/pip" install -q --no-index --find-links "$WHEELS" -r requirements.lock
    "$VENV/bin/pip" install -q --no-index --no-deps --no-build-isolation -e .
    echo "gpu_check: installed in $((SECONDS - start)) s" >&2
fi
left=$((LIMIT_S - (SECONDS - start) - 10))
exec timeout --kill-after=10 "$((left + 5))" "$VENV/bin/python" scripts/gpu_check.py --budget-s "$left" "$@"
