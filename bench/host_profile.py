"""Where the host part of a simulated frame goes (bench/GPU_NOTES.md: frame time = substep loop +
host work). Runs bench_gpu.py's scene once to compile and warm up, then the same run again under
cProfile, and prints the solver's own functions by cumulative time per frame. Warp + numpy only.

    PYTHONPATH=. python bench/host_profile.py [--device cuda:0] [--frames 8] [--tiny]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from bench_gpu import load, simulate  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--tiny", action="store_true", help="the small skirt scene (a CPU check of the script)")
    ap.add_argument("--top", type=int, default=30)
    args = ap.parse_args()

    import warp as wp

    wp.config.quiet = True
    wp.init()
    scene = load("skirt" if args.tiny else "dress")
    extent = float((scene["vertices"].max(0) - scene["vertices"].min(0)).max())
    dx, substeps = (extent / 25, 80) if args.tiny else (extent / 100, 400)
    simulate(scene, dx, substeps, args.device, args.frames)  # compile + warm caches
    prof = cProfile.Profile()
    prof.enable()
    r = simulate(scene, dx, substeps, args.device, args.frames)
    prof.disable()
    t = r.timing
    n = len(t["frame_s"])
    print(f"frames {n}: frame {1e3 * sum(t['frame_s']) / n:.2f} ms, substep loop {1e3 * sum(t['substep_loop_s']) / n:.2f}, "
          f"host {1e3 * sum(t['host_s']) / n:.2f} (means over all frames, profiler on)")
    stats = pstats.Stats(prof)
    rows = []
    for (path, line, name), (_cc, calls, tottime, cumtime, _callers) in stats.stats.items():
        if "solver" in path or "synchronize" in name or name in ("numpy", "assign", "capture_launch", "launch"):
            rows.append((cumtime, tottime, calls, f"{Path(path).name}:{line}({name})"))
    rows.sort(reverse=True)
    print(f"{'cum ms/frame':>12} {'own ms/frame':>12} {'calls/frame':>11}  function")
    for cum, own, calls, where in rows[:args.top]:
        print(f"{1e3 * cum / n:12.3f} {1e3 * own / n:12.3f} {calls / n:11.1f}  {where}")


if __name__ == "__main__":
    main()
