#!/bin/bash
# On the GPU machine, after bench/gpu_unpack.sh: `avatarbake build` of examples/production.
#   bench/production_gpu.sh OUT_DIR SECONDS
# The wheels the engine needs beyond the machine's own (usd-core, trimesh, meshio, newton)
# travel in .gpujob/usd (the first call only). Four stages run at once (the GPU has room; the
# 100k-sample metrics use the CPUs). The build stops cleanly at SECONDS (the engine keeps
# finished stages), so a second call on the same warm machine carries on. OUT_DIR gets the log and one archive of
# every JSON the build wrote (the fit, simulate, eval and stage provenance with wall times).
set -u
out=${1:?usage: bench/production_gpu.sh OUT_DIR SECONDS}; seconds=${2:?SECONDS}
mkdir -p "$out"
# the wheels once a machine: a second call on the same warm machine finds them installed
[ -d /tmp/site/pxr ] || python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .gpujob/usd/*.whl
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee -a "$out/build.log"
timeout --signal=INT "$seconds" python3 -m pipeline.cli -p examples/production build -j 4 2>&1 \
  | grep -v "^Module " | tee -a "$out/build.log"
echo "build exit ${PIPESTATUS[0]}" | tee -a "$out/build.log"
python3 -m pipeline.cli -p examples/production status 2>&1 | tee -a "$out/build.log"
(cd out/production && find . -name "*.json" -not -path "./.avatarbake/*" | tar czf "$out/production-json.tgz" -T -)
ls -la "$out"
