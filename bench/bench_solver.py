"""Solver benchmarks on this machine (CPU by default): speed against error, and cost scaling.

    PYTHONPATH=. .venv/bin/python bench/bench_solver.py [--device cpu] [--frames 4] [--quick]

(a) speed/error: the demo garment (skirt, garment_resolution 0.5, 720 vertices, on the 14k-face
    mannequin, test clip) over a grid of (dx, requested substeps); per-frame time and CD x 1e3
    (solver.metrics.chamfer_x1e3, mean over the simulated frames) against the finest setting.
(b) scaling: the garment at 1x, 2x, 4x its vertex count, and the scene's extent doubled (a second
    body 4 m away as an extra collider): time and grid memory follow the garment, not the scene.
(c) collider sample spacing (SolverConfig.collider_sample_spacing, in dx) at dx 0.02: time and
    CD x 1e3 against the same finest setting as (a).

Writes bench/results/solver-<device>.json (bench/benchmeta.py). Times: `sim_ms_per_frame` is wall
clock per simulated frame; `cpu_ms_per_frame` is the CPU time of the simulating thread (Warp's
CPU backend runs each kernel on it), which is what to compare on a shared machine.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchmeta  # noqa: E402

DEMO = dict(garment="skirt", garment_resolution=0.5, frames_per_clip=8)
SPEED_ERROR_GRID = dict(dx=(0.04, 0.03, 0.02), substeps=(100, 300))
FINEST = dict(dx=0.01, substeps=400)


def demo_scene(resolution=DEMO["garment_resolution"], n_frames=5, clip="test"):
    """(garment arrays, body faces, body frames, fps) of the demo scene's clip."""
    from stages.capture import make_garment, make_scene

    scene = make_scene(garment=DEMO["garment"], frames_per_clip=max(DEMO["frames_per_clip"], n_frames),
                       garment_resolution=DEMO["garment_resolution"])
    g = scene.garment if resolution == DEMO["garment_resolution"] else make_garment(DEMO["garment"], scene.body, resolution=resolution)
    sl = scene.clip_frames(clip)
    frames = scene.body_frames[sl][:n_frames]
    att = (g.attachment.vertex_ids, g.attachment.body_faces, g.attachment.barycentric, g.attachment.normal_offset)
    return dict(vertices=g.vertices, faces=g.faces, attachment=att, body_faces=scene.body.faces,
                body_frames=frames, fps=scene.fps)


def run(scene, dx, substeps, device, **kw):
    from solver.mpm import GarmentMaterial, simulate_garment

    t = time.perf_counter()
    r = simulate_garment(scene["vertices"], scene["faces"], scene["attachment"], scene["body_faces"], scene["body_frames"],
                         scene["fps"], GarmentMaterial(), dx, substeps, device=device, **kw)
    wall = time.perf_counter() - t
    tm = r.timing
    rec = {
        "dx": dx,
        "substeps_requested": substeps,
        "substeps": int(np.max(r.substeps)) if r.substeps.size else 0,
        "substeps_per_frame": r.substeps.tolist(),
        "garment_vertices": int(len(scene["vertices"])),
        "garment_faces": int(len(scene["faces"])),
        "frames": int(r.substeps.size),
        "sim_ms_per_frame": round(1e3 * float(np.mean(tm["frame_s"])), 1),
        "cpu_ms_per_frame": round(1e3 * float(np.mean(tm["frame_cpu_s"])), 1),
        "ms_per_substep_cpu": round(1e3 * float(np.sum(tm["frame_cpu_s"]) / max(1, r.substeps.sum())), 3),
        # the substep loop alone (no per-frame host set-up or checks): what follows the garment
        "substep_loop_ms_per_frame": round(1e3 * float(np.mean(tm["substep_loop_s"])), 1),
        "substep_loop_cpu_ms_per_frame": round(1e3 * float(np.mean(tm["substep_loop_cpu_s"])), 1),
        "total_wall_s": round(wall, 2),
        "grid_dims": tm["grid_dims"],
        "grid_nodes": tm["grid_nodes_per_instance"],
        "grid_bytes": tm["grid_bytes"],
        "particle_bytes": tm["particle_bytes"],
        "body_faces_total": tm["body_faces_total"],
        "body_faces_used_max": int(max(tm["body_faces_used"])) if tm["body_faces_used"] else 0,
        "collider_samples_splatted_max": int(max(tm["collider_samples_splatted"])) if tm["collider_samples_splatted"] else 0,
        "success": bool(r.success.all()),
        "max_edge_stretch": round(float(r.max_edge_stretch.max()), 4),
    }
    return rec, r


def reference(device, n_frames):
    scene = demo_scene(n_frames=n_frames + 1)
    ref_rec, ref = run(scene, FINEST["dx"], FINEST["substeps"], device)
    print("finest", ref_rec, flush=True)
    return scene, ref_rec, ref


def cd_against(r, ref, faces):
    from solver.metrics import chamfer_x1e3

    cds = [chamfer_x1e3(r.positions[0, n], faces, ref.positions[0, n], faces, n_samples=20_000, seed=n)
           for n in range(1, r.positions.shape[1])]
    return {"cd_x1e3": round(float(np.mean(cds)), 5), "cd_x1e3_last_frame": round(float(cds[-1]), 5)}


def sample_spacing(device, ref_parts, spacings=(0.5, 1.0, 1.5, 2.0), dx=0.02, substeps=300):
    from solver.mpm import SolverConfig

    scene, ref_rec, ref = ref_parts
    rows = []
    for spacing in spacings:
        rec, r = run(scene, dx, substeps, device, config=SolverConfig(collider_sample_spacing=spacing))
        rec.update(collider_sample_spacing=spacing, max_depth_m=round(float(r.max_depth.max()), 6), **cd_against(r, ref, scene["faces"]))
        rows.append(rec)
        print(rec, flush=True)
    return {"reference": ref_rec, "rows": rows, "dx": dx, "substeps_requested": substeps}


def speed_error(device, n_frames, quick, ref_parts):
    scene, ref_rec, ref = ref_parts
    faces = scene["faces"]
    rows = []
    grid = [(d, s) for d in SPEED_ERROR_GRID["dx"] for s in SPEED_ERROR_GRID["substeps"]]
    if quick:
        grid = [(0.04, 100), (0.02, 100)]
    for dx, sub in grid:
        rec, r = run(scene, dx, sub, device)
        rec.update(cd_against(r, ref, faces))
        rows.append(rec)
        print(rec, flush=True)
    return {"reference": ref_rec, "rows": rows, "cd_samples": 20_000,
            "note": "CD x 1e3 per frame against the finest setting, mean over the simulated frames; "
                    "the Poisson sampling floor at 20k samples on this ~1 m^2 skirt is ~0.03 (docs/solver.md)"}


def scaling(device, n_frames, dx):
    from stages.capture import make_garment, make_mannequin  # noqa: F401  (make_garment via demo_scene)

    rows = []
    for factor, res in ((1, 0.5), (2, 0.5 * 2 ** 0.5), (4, 1.0)):
        scene = demo_scene(resolution=res, n_frames=n_frames + 1)
        rec, _ = run(scene, dx, 1, device)
        rec.update(case=f"garment x{factor}", vertex_factor=factor)
        rows.append(rec)
        print(rec, flush=True)
    # scene extent doubled: a second mannequin 4 m away (an extra, distant collider)
    scene = demo_scene(n_frames=n_frames + 1)
    bf, fr = scene["body_faces"], scene["body_frames"]
    far = fr + np.array([4.0, 0.0, 0.0])
    scene2 = dict(scene, body_faces=np.concatenate([bf, bf + fr.shape[1]]), body_frames=np.concatenate([fr, far], axis=1))
    rec, _ = run(scene2, dx, 1, device)
    rec.update(case="scene extent doubled (second body 4 m away)", vertex_factor=1)
    rows.append(rec)
    print(rec, flush=True)
    return {"dx": dx, "substeps_requested": 1, "rows": rows,
            "note": "substeps requested 1: the solver's CFL bounds pick them (same for every case at equal dx)"}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--frames", type=int, default=4, help="simulated frames per run")
    ap.add_argument("--quick", action="store_true", help="2 settings and 2 frames (smoke)")
    ap.add_argument("--skip-speed-error", action="store_true")
    ap.add_argument("--skip-scaling", action="store_true")
    ap.add_argument("--skip-spacing", action="store_true")
    args = ap.parse_args()

    import warp as wp

    wp.config.quiet = True
    wp.init()
    n_frames = 2 if args.quick else args.frames
    rec = benchmeta.machine(args.device)
    name = f"solver-{args.device.replace(':', '')}"
    previous = benchmeta.RESULTS / f"{name}.json"
    if (args.skip_speed_error or args.skip_scaling or args.skip_spacing) and previous.exists():  # keep the parts not re-run
        old = json.loads(previous.read_text())
        rec.update({k: old[k] for k in ("speed_error", "scaling", "sample_spacing") if k in old})
    rec.update(benchmark="solver", demo_scene=DEMO, frames=n_frames)
    if not rec.get("card"):
        rec["card"] = rec.get("cpu")  # CPU runs: the processor is the card
    t0 = time.perf_counter()
    # warm-up: compile/load every kernel once so no run pays for it
    run(demo_scene(n_frames=2), 0.04, 1, args.device)
    ref_parts = reference(args.device, n_frames) if not (args.skip_speed_error and args.skip_spacing) else None
    if not args.skip_speed_error:
        rec["speed_error"] = speed_error(args.device, n_frames, args.quick, ref_parts)
    if not args.skip_spacing:
        rec["sample_spacing"] = sample_spacing(args.device, ref_parts, spacings=(1.0, 1.5) if args.quick else (0.5, 1.0, 1.5, 2.0))
    if not args.skip_scaling:
        rec["scaling"] = scaling(args.device, min(n_frames, 2), 0.02)
    # headline fields (issue 5): the demo garment at the default dx of the demo (0.02)
    rows = rec.get("speed_error", {}).get("rows", []) + rec.get("scaling", {}).get("rows", [])
    head = next((r for r in rows if r["dx"] == 0.02 and r["garment_vertices"] == 720), rows[0] if rows else {})
    for k in ("dx", "substeps", "garment_vertices", "sim_ms_per_frame", "cpu_ms_per_frame"):
        rec[k] = head.get(k)
    rec["bench_wall_s"] = round(time.perf_counter() - t0, 1)
    path = benchmeta.write(name, rec)
    print(path)


if __name__ == "__main__":
    main()
