#!/bin/bash
# On the GPU machine, after bench/gpu_unpack.sh: the physics-transfer experiments in one call.
#   bench/physics_transfer_gpu.sh OUT_DIR SECONDS [CASES_DIR]
# CASES_DIR holds case-stiff.npz and case-soft.npz from an earlier `physics_transfer.py truth`
# (Newton; its wheel travels in .gpujob/newton); without it `truth` runs first, in the
# background beside the fits on the committed demo capture. Then, each inside what is left of
# SECONDS: the bar's three captures (the demo, 5x stiffer, 5x softer), the start-state and window
# ablation on the demo, and the dx stability runs. At most 8 files land in OUT_DIR.
set -u
out=${1:?usage: bench/physics_transfer_gpu.sh OUT_DIR SECONDS [CASES_DIR]}; seconds=${2:?SECONDS}; cases=${3:-}
mkdir -p "$out"; log=$out/run.log
if ls .gpujob/newton/*.whl >/dev/null 2>&1; then
  python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .gpujob/newton/*.whl
fi
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee -a "$log"
lab() { python3 bench/physics_transfer.py "$@" 2>&1 | grep -v "^Module " | tee -a "$log"; }
left() { echo $((seconds - SECONDS - 30)); }
if [ -z "$cases" ]; then
  python3 bench/physics_transfer.py truth --out "$out" 2>&1 | grep -v "^Module " > "$out/truth.txt" &
  truth_pid=$!
  lab fit --out "$out" --tag fit --budget-s $((seconds / 4)) --variants rest velocity-motion
  wait "$truth_pid"; cat "$out/truth.txt" >> "$log"; rm -f "$out/truth.txt"
  cases=$out
fi
[ "$(left)" -gt 60 ] && lab fit --out "$out" --tag bar --budget-s $(($(left) * 3 / 5)) --variants velocity-motion \
  --case demo "$cases/case-stiff.npz" "$cases/case-soft.npz"
[ "$(left)" -gt 60 ] && lab fit --out "$out" --tag ablation --budget-s $(($(left) * 2 / 3)) \
  --variants rest-motion velocity rest --case demo
[ "$(left)" -gt 60 ] && lab fit --out "$out" --tag stability --budget-s $(($(left) - 60)) \
  --variants velocity-motion@0.01 velocity-motion@0.02 --case demo
ls -la "$out"
