#!/bin/bash
# On the GPU machine, after bench/gpu_unpack.sh: the physics-transfer experiments in one call.
# Newton's wheel travels in .gpujob/newton (bench/physics_transfer.py's `truth` needs it).
#   bench/physics_transfer_gpu.sh OUT_DIR SECONDS
# `truth` (Newton, the demo truth at 1x/2x/4x and the generated captures) runs in the background
# beside `fit` on the committed demo capture; then `fit` on the captures `truth` saved, then
# the dx stability runs, each inside what is left of SECONDS. At most 8 files land in OUT_DIR.
set -u
out=${1:?usage: bench/physics_transfer_gpu.sh OUT_DIR SECONDS}; seconds=${2:?SECONDS}
mkdir -p "$out"; log=$out/run.log
if ls .gpujob/newton/*.whl >/dev/null 2>&1; then
  python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .gpujob/newton/*.whl
fi
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee -a "$log"
lab() { python3 bench/physics_transfer.py "$@" 2>&1 | grep -v "^Module " | tee -a "$log"; }
python3 bench/physics_transfer.py truth --out "$out" 2>&1 | grep -v "^Module " > "$out/truth.txt" &
truth_pid=$!
lab fit --out "$out" --tag fit --budget-s $((seconds / 4)) --variants rest velocity-motion
wait "$truth_pid"; cat "$out/truth.txt" >> "$log"; rm -f "$out/truth.txt"
left=$((seconds - SECONDS - 30))
[ $left -gt 60 ] && lab fit --out "$out" --tag generated --budget-s $((left * 2 / 3)) --variants velocity-motion \
  --case "$out/case-demo4.npz" "$out/case-stiff.npz" "$out/case-soft.npz"
left=$((seconds - SECONDS - 30))
[ $left -gt 60 ] && lab fit --out "$out" --tag stability --budget-s $((left - 60)) \
  --variants velocity-motion@0.01 velocity-motion@0.02 --case "$out/case-demo4.npz"
ls -la "$out"
