"""The regenerated demo capture's truth against the other realisations of it.

Compares the committed capture (examples/demo/capture, Newton VBD at the settings its
truth/groundtruth.json records) with the test clip that bench/truth_convergence_cpu.py made at
2x (TRUTH_X2.npy) and with the GPU's run at the same settings (CASE.npz, saved by
`physics_transfer.py truth`): CD x 1e3 over each clip, 20k samples a mesh, and the capture's edge strain.

  python3 bench/truth_compare.py TRUTH_X2.npy CASE.npz OUT.json
"""
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.benchmeta import git_rev  # noqa: E402
from bench.physics_transfer import cd_sequence, demo_case, demo_generator_params, generator_scene, load_case  # noqa: E402
from solver.metrics import edge_strain, free_edges  # noqa: E402

capture = demo_case()
p = demo_generator_params()
scene = generator_scene(p)
edges = free_edges(scene.garment.faces, scene.garment.attachment.vertex_ids)
out = {"git_rev": git_rev(), "capture_settings": {"substeps": p["newton_substeps"], "iterations": p["newton_iterations"]}}
for k, s in capture.clips.items():
    st = edge_strain(capture.tracked[s], scene.garment.vertices, edges)
    out[f"strain_{k}"] = {"p99_worst_frame": max(st["p99"]), "max_worst_frame": max(st["max"])}
x2 = np.load(sys.argv[1]).astype(float)
out["test_capture_vs_cpu_half_settings"] = cd_sequence(capture.tracked[capture.clips["test"]], x2, capture.faces, 20000)
gpu = load_case(sys.argv[2])
for k in ("train", "test"):
    out[f"{k}_capture_vs_gpu_same_settings"] = cd_sequence(capture.tracked[capture.clips[k]], gpu.tracked[gpu.clips[k]],
                                                           capture.faces, 20000)
Path(sys.argv[3]).write_text(json.dumps(out, indent=1))
print(json.dumps({k: (v.get("cd_x1e3") if isinstance(v, dict) and "cd_x1e3" in v else v) for k, v in out.items()}))
