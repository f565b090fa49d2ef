#!/bin/bash
# Pack what a GPU round needs for the device machine, whose calls carry 64 MiB at most with the
# tree (bench/GPU_NOTES.md): the warp-lang wheel for Python 3.12 (~150 MB), unpacked without its
# examples and tests, xz-compressed (~98 MB) and split in two parts of < 50 MB, and the baseline
# tree `git archive BASELINE_REV bench solver`. Run from the project root; output in .gpujob/
# (git-ignored through .git/info/exclude). Takes ~3 minutes on 2 cores (xz -9).
#
#   bench/gpu_pack.sh [BASELINE_REV [WARP_VERSION]]      defaults: 2b8324d, 1.19.0
#
# Then, on the device, two calls back to back (a machine stays warm ~30 s between calls):
#   1. carry [".gpujob/wp1"]                      command: mkdir -p /tmp/p && cp .gpujob/wp1/* /tmp/p/
#   2. carry [".gpujob/wp2", ".gpujob/base"]      command: bash bench/gpu_unpack.sh && \
#        PYTHONPATH=/tmp/site AVATARBAKE_GIT_REV=<this tree's short rev> \
#        bench/gpu_round.sh $OUT .gpujob/base BASELINE_REV -- [bench_gpu.py options]
#   (the device's copy of the tree has no .git, hence the revision named in the command)
set -euo pipefail
base_rev=${1:-2b8324d}
warp_version=${2:-1.19.0}
root=$(git rev-parse --show-toplevel); cd "$root"
for p in /.gpujob/ /.whl/; do grep -qx "$p" .git/info/exclude 2>/dev/null || echo "$p" >> .git/info/exclude; done
rm -rf .gpujob && mkdir -p .gpujob/wp1 .gpujob/wp2 .gpujob/base .whl
wheel=$(ls .whl/warp_lang-"$warp_version"-*.whl 2>/dev/null | head -1 || true)
if [ -z "$wheel" ]; then
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
    -d .whl "warp-lang==$warp_version"
  wheel=$(ls .whl/warp_lang-"$warp_version"-*.whl | head -1)
fi
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
(cd "$tmp" && unzip -q "$root/$wheel" && rm -rf warp/examples warp/tests && tar cf - warp warp_lang-*.dist-info) \
  | xz -9 -T2 > "$tmp/warp.tar.xz"
split -n 2 "$tmp/warp.tar.xz" "$tmp/part."
mv "$tmp/part.aa" .gpujob/wp1/warp.tar.xz.aa
mv "$tmp/part.ab" .gpujob/wp2/warp.tar.xz.ab
git archive "$base_rev" bench solver | tar x -C .gpujob/base
du -sh .gpujob/wp1 .gpujob/wp2 .gpujob/base
echo "baseline $base_rev in .gpujob/base; warp-lang $warp_version in .gpujob/wp1 + .gpujob/wp2"
