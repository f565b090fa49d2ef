#!/bin/bash
# On the GPU machine, after bench/gpu_unpack.sh: the physics-transfer experiments in one call.
# Newton's wheel travels in .gpujob/newton (bench/physics_transfer.py's `truth` needs it).
#   bench/physics_transfer_gpu.sh OUT_DIR SECONDS [fit options]
# `truth` runs in the background beside `fit` on the demo capture (one GPU, both small); then,
# inside SECONDS, `fit` on the captures `truth` generated. Everything lands in OUT_DIR.
set -u
out=${1:?usage: bench/physics_transfer_gpu.sh OUT_DIR SECONDS [fit options]}; shift
seconds=${1:?SECONDS}; shift
mkdir -p "$out"
if ls .gpujob/newton/*.whl >/dev/null 2>&1; then
  python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .gpujob/newton/*.whl
fi
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader || true
if [ "${SKIP_TRUTH:-0}" != 1 ]; then
  python3 bench/physics_transfer.py truth --out "$out" > "$out/truth.log" 2>&1 &
  truth_pid=$!
fi
python3 bench/physics_transfer.py fit --out "$out" --budget-s $((seconds / 2)) "$@" 2>&1 | tee "$out/fit.log" | grep -v "^Module "
[ -n "${truth_pid:-}" ] && { wait "$truth_pid"; grep -v "^Module " "$out/truth.log" | tail -12; }
left=$((seconds - SECONDS - 60))
if [ -f "$out/case-stiff.npz" ] && [ $left -gt 60 ]; then
  python3 bench/physics_transfer.py fit --out "$out" --tag generated --budget-s $left --variants velocity \
    --case "$out/case-stiff.npz" "$out/case-soft.npz" 2>&1 | tee "$out/generated.log" | grep -v "^Module "
fi
ls -la "$out"
