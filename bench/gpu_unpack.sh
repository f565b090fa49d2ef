#!/bin/bash
# On the device machine (bench/gpu_pack.sh made the parts): put the second warp part beside the
# first one (copied to /tmp/p by the previous call), join, unpack into /tmp/site, check Warp sees
# the GPU. Then PYTHONPATH=/tmp/site makes it importable.
set -euo pipefail
mkdir -p /tmp/p /tmp/site
cp .gpujob/wp2/* /tmp/p/
[ -f /tmp/p/warp.tar.xz.aa ] || { echo "gpu_unpack: /tmp/p/warp.tar.xz.aa missing: the machine was not the one the first part went to; send it again" >&2; exit 2; }
if command -v xz >/dev/null; then
  cat /tmp/p/warp.tar.xz.aa /tmp/p/warp.tar.xz.ab | xz -d -T0 | tar x -C /tmp/site
else
  cat /tmp/p/warp.tar.xz.aa /tmp/p/warp.tar.xz.ab | python3 -c \
    "import sys, tarfile; tarfile.open(fileobj=sys.stdin.buffer, mode='r|xz').extractall('/tmp/site')"
fi
PYTHONPATH=/tmp/site python3 -c "import warp as wp; wp.config.quiet = True; wp.init(); print('warp', wp.config.version, wp.get_device('cuda:0').name)"
