"""Is the capture's truth converged? The demo capture's test clip regenerated on the CPU.

The generator's Newton VBD garment for the test clip (the same scene, material, settle frames and
seed as examples/demo/capture/truth/groundtruth.json) at FACTOR times its substeps and
iterations; compared with the committed capture (CD x 1e3, 20k samples a mesh) and measured for
edge strain against the undeformed garment. The GPU route is `physics_transfer.py truth`; this
one needs no GPU (about 12 s a frame at 2x on one core).

  python3 bench/truth_convergence_cpu.py FACTOR OUT_DIR     -> OUT_DIR/truth_test_x{FACTOR}.npy/.json
"""
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.physics_transfer import cd_sequence, demo_case, demo_generator_params, generator_scene  # noqa: E402
from solver.metrics import edge_strain, free_edges  # noqa: E402
from stages.capture.groundtruth_newton import simulate_ground_truth  # noqa: E402

p = demo_generator_params()
f = int(sys.argv[1])
out_dir = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(".")
scene = generator_scene(p)
g, att = scene.garment, scene.garment.attachment
clip = scene.clips[1]
w = slice(clip.start, clip.end + 1)
t = time.time()
r = simulate_ground_truth(scene.body_frames[w], scene.body.faces, g.vertices, g.faces, att.vertex_ids, att.body_faces,
                          att.barycentric, p["fps"],
                          material={"stretch_stiffness": p["stretch_stiffness"], "area_stiffness": p["stretch_stiffness"],
                                    "density": p["density"]},
                          substeps=p["newton_substeps"] * f, device="cpu", iterations=p["newton_iterations"] * f,
                          max_speed=p["newton_max_speed"], settle_frames=p["settle_frames"], seed=p["seed"],
                          progress=lambda d, n: print(d, n, time.time() - t, flush=True))
np.save(out_dir / f"truth_test_x{f}.npy", r.positions)
demo = demo_case()
edges = free_edges(g.faces, att.vertex_ids)
st = edge_strain(r.positions.astype(float), g.vertices, edges)
st0 = edge_strain(demo.tracked[demo.clips["test"]], g.vertices, edges)
out = {"factor": f, "wall_s": time.time() - t,
       "vs_committed": cd_sequence(r.positions, demo.tracked[demo.clips["test"]], demo.faces, 20000),
       "max_strain": max(st["max"]), "p99_strain": max(st["p99"]), "committed_max_strain": max(st0["max"]),
       "committed_p99_strain": max(st0["p99"])}
(out_dir / f"truth_test_x{f}.json").write_text(json.dumps(out, indent=1))
print(json.dumps(out)[:600])
