#!/usr/bin/env bash
# The GPU check in one command of at most 8 minutes (GPU_CHECK_LIMIT_S, default 480), on a machine with Python,
# torch, torchvision and the NVIDIA driver that reaches no package registry. Without a working venv
# (OPDSYNTH_VENV, default ./.venv) it makes one from the bundle of `make gpu-bundle` (OPDSYNTH_BUNDLE, default
# ./.gpu_bundle): `scripts/gpu_bundle.py install`, --no-index, on top of the machine's own packages; the install
# time counts against the limit. Then scripts/gpu_check.py runs every step and writes one JSON (default
# out/gpu_check.json). Arguments go to gpu_check.py, e.g. `--device cpu --tiny` (the suite's dry run) or
# `--only render_none,train_amp` (a rerun of some steps); without --samples it renders the bundle's objects.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
LIMIT_S="${GPU_CHECK_LIMIT_S:-480}"
BUNDLE="${OPDSYNTH_BUNDLE:-$REPO/.gpu_bundle}"
PY="${PY:-python3}"
VENV="${OPDSYNTH_VENV:-$REPO/.venv}"
start=$SECONDS
if ! "$VENV/bin/python" -c "import opdsynth_cli, sapien, torch" >/dev/null 2>&1; then
    if [ ! -f "$BUNDLE/manifest.json" ]; then
        echo "gpu_check: no working venv $VENV and no bundle $BUNDLE: run \`make gpu-bundle\` where a package" \
            "registry is reachable and bring .gpu_bundle here (or set OPDSYNTH_BUNDLE)" >&2
        exit 2
    fi
    echo "gpu_check: installing $VENV from $BUNDLE (--no-index)" >&2
    "$PY" scripts/gpu_bundle.py install --bundle "$BUNDLE" --venv "$VENV"
fi
# The Vulkan loader and glvnd libraries that the install found missing on this machine, unpacked in the venv.
if [ -d "$VENV/gl/usr/lib/x86_64-linux-gnu" ]; then
    export LD_LIBRARY_PATH="$VENV/gl/usr/lib/x86_64-linux-gnu${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
fi
args=("$@")
if [[ " $* " != *" --samples"* ]] && [ -d "$VENV/shared/partnet_mobility_samples" ]; then
    args+=(--samples "$VENV/shared/partnet_mobility_samples")
fi
left=$((LIMIT_S - (SECONDS - start) - 10))
exec timeout --kill-after=10 "$((left + 5))" "$VENV/bin/python" scripts/gpu_check.py --budget-s "$left" "${args[@]}"
