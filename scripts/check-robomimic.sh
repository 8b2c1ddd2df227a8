#!/usr/bin/env bash
# Train robomimic's own algorithms (BC, IQL, ...) for a few steps on a farm shard, in robomimic's own environment.
#
#   bash scripts/check-robomimic.sh                       # only build .venv-robomimic
#   bash scripts/check-robomimic.sh ALGO SHARD.hdf5 OUT_DIR    # train ALGO (scripts/robomimic_train.py)
#
# robomimic 0.3.0's training imports torchvision, and no torchvision wheel loads beside the project's
# torch 2.13.0 CPU build ("operator torchvision::nms does not exist"), so robomimic trains in its own
# environment, .venv-robomimic, built from requirements-robomimic.lock (exact pins; torch 2.14.1 and
# torchvision 0.29.1, a CUDA build that runs on the CPU). robomimic's code itself is the one `make setup`
# puts in .deps/robomimic. The project's .venv is never touched; the build is skipped when the
# environment matches the lock already.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${ROBOMIMIC_VENV:-$ROOT/.venv-robomimic}"
LOCK="$ROOT/requirements-robomimic.lock"
STAMP="$VENV/.installed"
PYTHON="${ROBOMIMIC_PYTHON:-python3.11}"
CODE="$ROOT/.deps/robomimic"

build_venv() {
    if ! command -v "$PYTHON" >/dev/null; then
        echo "check-robomimic: $PYTHON not found (set ROBOMIMIC_PYTHON)" >&2
        exit 2
    fi
    echo "check-robomimic: building $VENV from $LOCK (about 5 GB of torch wheels, minutes)" >&2
    rm -rf "$VENV"
    "$PYTHON" -m venv "$VENV"
    # --no-deps: robomimic's metadata asks for egl_probe (a CMake build, only for rendering robosuite
    # rollouts); the lock holds what training imports, checked below.
    "$VENV/bin/pip" install -q --no-deps -r "$LOCK"
    PYTHONPATH="$CODE" "$VENV/bin/python" -c "import robomimic.algo, robomimic.utils.train_utils, tensorboardX"
    cp "$LOCK" "$STAMP"
}

if [[ ! -f "$CODE/robomimic/__init__.py" ]]; then
    echo "check-robomimic: robomimic is not in $CODE; run \`make robomimic\`" >&2
    exit 2
fi
if [[ ! -f "$STAMP" ]] || ! cmp -s "$LOCK" "$STAMP"; then
    build_venv
fi

if [[ $# -eq 0 ]]; then
    echo "check-robomimic: $VENV is ready"
    exit 0
fi
if [[ $# -ne 3 ]]; then
    echo "usage: bash scripts/check-robomimic.sh [ALGO SHARD.hdf5 OUT_DIR]" >&2
    exit 2
fi
PYTHONPATH="$CODE" exec "$VENV/bin/python" "$ROOT/scripts/robomimic_train.py" "$1" "$2" "$3"
