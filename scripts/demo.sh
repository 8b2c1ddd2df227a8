#!/usr/bin/env bash
# The main job end to end on an embedded local Ray and local files:
# environments -> expert datasets (3 embodiments) -> HPT pre-training -> parallel evaluation -> success table.
set -euo pipefail
out=${1:-out/demo}
farm=.venv/bin/farm
workers=${DEMO_WORKERS:-2}
# A fresh run every time: an earlier demo's datasets (perhaps from older experts) or checkpoint are
# not resumed into this one.
rm -rf "$out"
mkdir -p "$out"
train_envs=(metaworld/sawyer/reach-v3 pybullet/kuka/pick-cube gymnasium/fetch/reach)

echo "== 1/6 registered environments"
$farm envs | tail -n 3

echo "== 2/6 a few steps in one env per simulator family; camera views -> $out/preview/contact_sheet.png"
$farm preview --steps 10 --image-size 96 --out "$out/preview" \
  metaworld/sawyer/pick-place-v3 robosuite/panda/Lift pybullet/kuka/pick-cube maniskill/panda/PickCube-v1 \
  gymnasium/fetch/pick-and-place

echo "== 3/6 expert demonstrations for ${#train_envs[@]} embodiments -> $out/data"
gen_args=()
for e in "${train_envs[@]}"; do gen_args+=(--env "$e"); done
$farm generate "${gen_args[@]}" --episodes "${DEMO_EPISODES:-16}" --image-size 64 --workers "$workers" \
  --out "$out/data"
$farm verify "$out/data"
# Two of the demonstrations as videos and a filmstrip (from the stored frames).
$farm replay "$out/data/pybullet__kuka__pick-cube" --episodes 0 1 --out "$out/replay"

echo "== 4/6 pre-train HPT-small on the union of the datasets -> $out/ckpt"
$farm train --data "$out/data" --model small --encoder keypoints --steps "${DEMO_TRAIN_STEPS:-400}" \
  --batch-size 32 --out "$out/ckpt"

# farm eval's default seeds (the evaluation range, 1000000 on) are held out from farm generate's (0 on):
# the checkpoint is not scored on the initial states of its own demonstrations.
echo "== 5/6 closed-loop evaluation on held-out seeds: HPT checkpoint vs scripted expert vs random, same seeds"
eval_args=()
for e in "${train_envs[@]}"; do eval_args+=(--env "$e"); done
$farm eval --policy "$out/ckpt" --policy expert --policy random "${eval_args[@]}" \
  --episodes "${DEMO_EVAL_EPISODES:-6}" --workers "$workers" --videos 1 --out "$out/eval"

echo "== 6/6 done: report $out/eval/report.html, videos $out/eval/videos, loss curve in $out/ckpt"
