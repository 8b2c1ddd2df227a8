#!/usr/bin/env bash
# The main job end to end on an embedded local Ray and local files.
set -euo pipefail
out=${1:-out/demo}
farm=.venv/bin/farm
mkdir -p "$out"
echo "== 1. registered environments"
$farm envs | tail -n 4
echo "== 2. a few steps in one env per simulator family; camera views saved"
$farm preview --steps 10 --image-size 96 --out "$out/preview" \
  metaworld/sawyer/pick-place-v3 robosuite/panda/Lift pybullet/kuka/pick-cube maniskill/panda/PickCube-v1 \
  gymnasium/adroit/relocate
