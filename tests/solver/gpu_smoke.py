"""Manual GPU check and timing (not collected by pytest): python tests/solver/gpu_smoke.py

1. the CUDA path agrees with the CPU path on a small scene;
2. per-frame time at the reference resolution (10.2k-vertex sheet, 1 m, dx = extent/100,
   400 substeps a frame at 25 fps) on a sphere body, moving box grid vs the dense 201^3 cube,
   and a batch of 4 instances.
"""

import os
import sys
import time

sys.path.insert(0, os.path.dirname(__file__))

import numpy as np  # noqa: E402
import warp as wp  # noqa: E402

from solver.mpm import GarmentMaterial, SolverConfig, simulate_garment  # noqa: E402
from solver_scenes import CLOTH, icosphere, sheet, static_frames  # noqa: E402


def main():
    wp.init()
    dev = "cuda:0"
    print("warp", wp.__version__, "device", wp.get_device(dev).name)
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(9, 9, 0.2, 0.2, 0.1)
    mats = [CLOTH, CLOTH.replace(isotropic=True)]
    cfg = SolverConfig(margin_cells=4)
    a = simulate_garment(v, f, None, sf, static_frames(sv, 6), 25.0, mats, 0.025, 40, device="cpu", config=cfg)
    b = simulate_garment(v, f, None, sf, static_frames(sv, 6), 25.0, mats, 0.025, 40, device=dev, config=cfg)
    print("cpu-vs-cuda max |dx|", float(np.abs(a.positions - b.positions).max()), "ok", bool(b.success.all()))

    sv, sf = icosphere(4, 0.3)
    v, f = sheet(101, 101, 1.0, 1.0, 0.32)
    n = 8
    for label, mats, conf in (
        ("box B=1", GarmentMaterial(), SolverConfig()),
        ("box B=4", [GarmentMaterial()] * 4, SolverConfig()),
        ("dense201 B=1", GarmentMaterial(), SolverConfig(dense_box=((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)))),
    ):
        t = time.perf_counter()
        r = simulate_garment(v, f, None, sf, static_frames(sv, n), 25.0, mats, 0.01, 400, device=dev, config=conf)
        fs = np.array(r.timing["frame_s"])
        print(label, "V", len(v), "substeps", r.substeps.tolist(), "ms/frame (after 2 warm-up)", round(1000 * fs[2:].mean(), 1),
              "grid", r.timing["grid_dims"], "grid MB", round(r.timing["grid_bytes"] / 1e6, 1), "ok", bool(r.success.all()),
              "total s", round(time.perf_counter() - t, 1))


if __name__ == "__main__":
    main()
