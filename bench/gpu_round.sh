#!/bin/bash
# One GPU round in one call (bench/GPU_NOTES.md): this tree's bench_gpu.py with the variants
# given, then a baseline tree timed on the same card, then a kernel-level ncu pass of one eager
# frame (last: it takes the longest, and a call cut short keeps the two timings). Run from the
# project root on the GPU machine, with Warp importable:
#
#   bench/gpu_round.sh OUT_DIR [BASELINE_DIR [BASELINE_REV]] [-- bench_gpu.py options]
#
# BASELINE_DIR holds `git archive REV bench solver` of the baseline; AVATARBAKE_GIT_REV names
# this tree's revision where it was copied without .git. The options go to both runs (the
# baseline skips the variants and the parts that do not time the simulation). Results:
# OUT_DIR/results (this tree), OUT_DIR/baseline, OUT_DIR/ncu.txt.
set -u
out=${1:?usage: bench/gpu_round.sh OUT_DIR [BASELINE_DIR [BASELINE_REV]] [-- bench_gpu.py options]}
shift
mkdir -p "$out" && out=$(cd "$out" && pwd)
base=""; base_rev="baseline"
if [ $# -gt 0 ] && [ "$1" != "--" ]; then base=$1; shift; fi
if [ $# -gt 0 ] && [ "$1" != "--" ]; then base_rev=$1; shift; fi
[ "${1:-}" = "--" ] && shift
root=$(pwd)
t0=$(date +%s)
mkdir -p "$out/results" "$out/baseline"
nvidia-smi --query-gpu=name,driver_version --format=csv || true
PYTHONPATH=$root:${PYTHONPATH:-} python3 bench/bench_gpu.py --out "$out/results" "$@"
echo "=== this tree: $(( $(date +%s) - t0 )) s"
if [ -n "$base" ]; then
  (cd "$base" && AVATARBAKE_GIT_REV=$base_rev PYTHONPATH=$PWD:${PYTHONPATH:-} \
     python3 bench/bench_gpu.py --out "$out/baseline" "$@" --skip variants,dense,fit,raster,agreement)
  echo "=== baseline $base_rev: $(( $(date +%s) - t0 )) s"
fi
if command -v ncu >/dev/null; then
  PYTHONPATH=$root:${PYTHONPATH:-} timeout 300 ncu --clock-control none --section SpeedOfLight --section LaunchStats \
    --section Occupancy --section WarpStateStats --section MemoryWorkloadAnalysis \
    -k "regex:p2g_particles|splat_body|prepare_samples|update_nodes|g2p_vertices|update_elements|element_stress|particle_bounds" \
    -s 70 -c 14 python3 bench/ncu_frame.py > "$out/ncu.txt" 2>&1 || echo "ncu failed (see $out/ncu.txt)"
  echo "=== ncu: $(( $(date +%s) - t0 )) s"
fi
