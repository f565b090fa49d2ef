"""Batch bakes on 1 vs 2 local Dask workers (same machine): wall time and ratio.

Builds a tiny project (tests/stages/tiny_capture.py) with N motions, once up to the asset,
then times `avatarbake bake-batch --executor dask -j W` for W = 1 and 2 from the same starting
state (simulate + bake of every motion), median of `--repeats`. Writes bench/results/farm-cpu.json.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT / "tests" / "stages"))
import benchmeta  # noqa: E402
from tiny_capture import write_tiny_capture  # noqa: E402

HEAD = """[project]
name = "farm-bench"
[fit_physics]
frames = 3
iterations = 1
dx = 0.05
substeps = 20
sensitivity = false
[simulate]
dx = 0.05
substeps = 20
max_frames = {frames}
"""


def cli(project: Path, *args) -> float:
    env = {k: v for k, v in os.environ.items() if k != "AVATARBAKE_STAGES"}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pipeline.cli", "-q", "-p", str(project), *args], env=env,
                   check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--motions", type=int, default=4)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        base.mkdir()
        write_tiny_capture(base / "capture", frames_per_clip=args.frames)
        motions = "".join(f'[[motion]]\nname = "m{i}"\nsource = "capture:{"test" if i % 2 else "train"}"\n'
                          for i in range(args.motions))
        (base / "avatarbake.toml").write_text(HEAD.format(frames=args.frames) + motions)
        cli(base, "build", "asset")
        times = {}
        for workers in (1, 2):
            runs = []
            for _ in range(args.repeats):
                work = Path(tmp) / f"w{workers}"
                shutil.rmtree(work, ignore_errors=True)
                shutil.copytree(base, work, symlinks=True)
                runs.append(cli(work, "bake-batch", "--executor", "dask", "-j", str(workers)))
            times[workers] = statistics.median(runs)
    record = dict(benchmeta.machine("cpu"), benchmark="farm", motions=args.motions, frames=args.frames,
                  dx=0.05, substeps=20, bake_batch_s={str(k): round(v, 2) for k, v in times.items()},
                  speedup_2_vs_1=round(times[1] / times[2], 3),
                  note="includes Dask LocalCluster start-up and each worker's Warp kernel-cache load")
    print(json.dumps(record, indent=2))
    print("wrote", benchmeta.write("farm-cpu", record))


if __name__ == "__main__":
    main()
