"""One frame of the bench dress with eager launches (no CUDA graph), for Nsight Compute to
profile the solver's kernels one by one. On the GPU machine:

    ncu --clock-control none --section SpeedOfLight --section Occupancy --section WarpStateStats \\
        -k "regex:p2g_particles|splat_body|update_nodes|g2p_vertices|update_elements|element_stress" \\
        -s 70 -c 14 python3 bench/ncu_frame.py [key=value ...]

key=value pairs are SolverConfig overrides (integers), e.g. gather_block=32. Only Warp and
numpy are imported (plus this directory's bench_gpu for the scene)."""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import warp as wp  # noqa: E402

import bench_gpu  # noqa: E402


def main(argv):
    from solver.mpm import SolverConfig

    overrides = {"cuda_graphs": False}
    for item in argv:
        key, _, value = item.partition("=")
        if not value:
            raise SystemExit(f"ncu_frame.py: expected key=value, got {item!r}")
        overrides[key] = int(value)
    wp.config.quiet = True
    scene = bench_gpu.load("dress")
    extent = float((scene["vertices"].max(0) - scene["vertices"].min(0)).max())
    result = bench_gpu.simulate(scene, extent / 100, 400, "cuda:0", 1, config=SolverConfig(**overrides))
    print("success", bool(result.success.all()), "substeps", result.substeps.tolist())


if __name__ == "__main__":
    main(sys.argv[1:])
