"""GPU benchmark in one call: cloth MPM at the reference resolution, dense-cube ratio, rasterizer,
CPU-vs-GPU agreement. Needs only warp + numpy (the scene comes from bench/data/gpu_scene.npz).

    PYTHONPATH=. python bench/bench_gpu.py --out bench/results            # on the GPU machine
    PYTHONPATH=. python bench/bench_gpu.py --device cpu --tiny --out /tmp/x  # logic check on CPU

Writes DIR/gpu-<card>.json (card, driver, warp_version, git_rev, sim_ms_per_frame,
dense_sim_ms_per_frame, render_fps_1080p_100k, floor_ms_per_frame with its formula, settings)
and prints it. Simulation times are wall clock per simulated frame after warm-up frames, the
device synchronised at every frame end (simulate_garment reads the garment back each frame).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import benchmeta  # noqa: E402

SCENE = HERE / "data" / "gpu_scene.npz"
# HBM bandwidth by card name [bytes/s] (vendor peak): the floor uses it
HBM = (("H200", 4.8e12), ("H100 PCIe", 2.0e12), ("H100 NVL", 3.9e12), ("H100", 3.35e12), ("A100", 2.0e12))
AGREEMENT_TOL_M = 1.0e-3  # max vertex difference CPU vs GPU after 3 frames of the skirt at dx = 4 cm


def load(prefix):
    d = np.load(SCENE)
    g = {k[len(prefix) + 1:]: d[k] for k in d.files if k.startswith(prefix + "_")}
    g["attachment"] = (g["att_vertex"], g["att_face"], g["att_bary"])
    g["fps"] = float(g["fps"])
    return g


def simulate(scene, dx, substeps, device, n_frames, config=None, check_depth=True):
    from solver.mpm import GarmentMaterial, simulate_garment

    return simulate_garment(scene["vertices"], scene["faces"], scene["attachment"], scene["body_faces"],
                            scene["body_frames"][:n_frames + 1], scene["fps"], GarmentMaterial(), dx, substeps,
                            device=device, config=config, check_depth=check_depth)


def frame_stats(r, warmup):
    fs = np.asarray(r.timing["frame_s"])[warmup:]
    ss = np.asarray(r.timing["substep_loop_s"])[warmup:]
    return {
        "sim_ms_per_frame": round(1e3 * float(fs.mean()), 3),
        "substep_loop_ms_per_frame": round(1e3 * float(ss.mean()), 3),
        "host_ms_per_frame": round(1e3 * float((fs - ss).mean()), 3),
        # where the host part goes (simulate_garment's HOST_PARTS; the rest is bookkeeping)
        "host_parts_ms_per_frame": {name: round(1e3 * float(np.mean(t[warmup:])), 3)
                                    for name, t in r.timing.get("host_parts_s", {}).items()},
        "frame_ms_all": [round(1e3 * x, 2) for x in r.timing["frame_s"]],
        "substeps": r.substeps.tolist(),
        "grid_dims": r.timing["grid_dims"],
        "grid_bytes": r.timing["grid_bytes"],
        "graph_captures": r.timing.get("graph_captures"),
        "graph_launches": r.timing.get("graph_launches"),
        "graph_chained_edges": r.timing.get("graph_chained_edges"),
        # pipeline_frames: frames set up ahead and kept / run again
        "frames_ahead": r.timing.get("frames_ahead"),
        "ahead_misses": r.timing.get("ahead_misses"),
        "success": bool(r.success.all()),
        "first_failure": r.first_failure(0),
        "collider_samples_splatted_max": int(max(r.timing["collider_samples_splatted"])),
        "body_faces_used_max": int(max(r.timing["body_faces_used"])),
    }


def occupied_nodes(x, dx, block=1):
    """Distinct grid nodes in the quadratic B-spline stencils of the points x (N, 3); block > 1:
    distinct block^3-node blocks holding them (on the world lattice; the solver's box origin
    shifts the block edges, so this is an estimate of the blocks the node pass visits)."""
    base = np.floor(x / dx - 0.5).astype(np.int64)
    offs = np.stack(np.meshgrid([0, 1, 2], [0, 1, 2], [0, 1, 2], indexing="ij"), -1).reshape(-1, 3)
    nodes = (base[:, None, :] + offs[None]).reshape(-1, 3)
    return int(np.unique(np.floor_divide(nodes, block), axis=0).shape[0])


def floor_estimate(scene, r, dx, substeps, bandwidth):
    """Bytes that one substep must move through HBM (caches assumed to absorb the 27-node stencil
    re-reads and the atomics' read-modify-write), and the resulting ms per frame."""
    v = len(scene["vertices"])
    t = len(scene["faces"])
    s = int(max(r.timing["collider_samples_splatted"]))
    box = int(r.timing["grid_nodes_per_instance"])
    x = r.positions[0, -1].astype(np.float64)
    cen = x[scene["faces"]].mean(axis=1)
    occ = occupied_nodes(np.concatenate([x, cen]), dx)
    # the node pass visits the 4^3 blocks that stencils touch (block_list), not the whole box
    visited = min(box, 64 * occupied_nodes(np.concatenate([x, cen]), dx, block=4))
    per = {
        # x, v, C read by P2G (60) + mass, force (16); G2P reads x (12), writes x, v, C (60)
        "vertex": 148,
        # stress: 3 gathered x (36), d3 12, R0^-1 36, volume 4, force scatter 36, normal column 12;
        # element P2G: 3 x + 3 v (72), elem x, v (24), mass 4; stress P2G: x, d3, column (36);
        # update: 3 x + 3 v (72), x, d3 (24), R0^-1 36, writes x, v, d3 (36)
        "triangle": 136 + 100 + 36 + 168,
        # face id 4, barycentric 12, group (8 + ~3 face ids 12), 3 corner x + v (72)
        "collider_sample": 108,
        # occupied node (float4 accumulators): P2G flush momentum+mass (16), collider sums (32),
        # attachment (16), update reads those 64 and writes v (12) + clears them (64), G2P and
        # the element update read v (12)
        "occupied_node": 216,
        # empty node of a visited block: update reads momentum+mass (16), writes v (12)
        "empty_node": 28,
    }
    nbytes = (v * per["vertex"] + t * per["triangle"] + s * per["collider_sample"]
              + occ * per["occupied_node"] + max(visited - occ, 0) * per["empty_node"])
    return {
        "floor_ms_per_frame": round(1e3 * substeps * nbytes / bandwidth, 3),
        "bytes_per_substep": int(nbytes),
        "formula": "floor_ms_per_frame = 1e3 * substeps * (V*b_vertex + T*b_triangle + S*b_sample + "
                   "N_occupied*b_occupied + (N_visited - N_occupied)*b_empty) / HBM_bandwidth; N_visited = nodes "
                   "of the 4^3 blocks the stencils touch (the listed node pass), at most the box",
        "bytes_per_item": per,
        "counts": {"V": v, "T": t, "S": s, "N_occupied": occ, "N_visited": visited, "N_box": box, "substeps": int(substeps)},
        "hbm_bytes_per_s": bandwidth,
    }


def parse_overrides(spec: str) -> dict:
    """'key=value,key=value' -> SolverConfig keyword arguments (numbers)."""
    return {key.strip(): float(val) if "." in val else int(val) for key, val in (item.split("=") for item in spec.split(","))}


def kernel_profile(scene, dx, substeps, device, config):
    """Per-kernel device time of the second simulated frame (eager launches, no graph)."""
    import warp as wp

    simulate(scene, dx, substeps, device, 1, config=config)  # compile + warm
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
    r = simulate(scene, dx, substeps, device, 2, config=config)
    results = wp.timing_end()
    by_name = {}
    for t in results:
        name = t.name.split("(")[0].replace("forward kernel ", "")
        total, count = by_name.get(name, (0.0, 0))
        by_name[name] = (total + t.elapsed, count + 1)
    frames = 2
    top = sorted(({"kernel": k, "ms_per_frame": round(v[0] / frames, 3), "launches_per_frame": v[1] / frames,
                   "us_per_launch": round(1e3 * v[0] / max(v[1], 1), 2)} for k, v in by_name.items()),
                 key=lambda e: -e["ms_per_frame"])
    return {"frames": frames, "kernel_ms_per_frame": round(sum(v[0] for v in by_name.values()) / frames, 3),
            "eager_sim_ms_per_frame": round(1e3 * float(np.mean(r.timing["frame_s"])), 3), "top": top}


def fit_bench(scene, dx, substeps, device, n_frames, iterations):
    """Wall time of fit_garment_physics on n_frames of tracked meshes made by our solver at 2x E."""
    from solver.fit import fit_garment_physics
    from solver.mpm import GarmentMaterial, simulate_garment

    base = GarmentMaterial()
    truth = base.replace(youngs_modulus=2.0 * base.youngs_modulus)
    frames = scene["body_frames"][:n_frames]
    tracked = simulate_garment(scene["vertices"], scene["faces"], scene["attachment"], scene["body_faces"], frames,
                               scene["fps"], [truth], dx, substeps, device=device).positions[0]
    t0 = time.perf_counter()
    result = fit_garment_physics(scene["vertices"], scene["faces"], scene["attachment"], scene["body_faces"], frames,
                                 scene["fps"], tracked, base, dx=dx, substeps=substeps, device=device,
                                 iterations=iterations, fit_alpha=False)
    wall = time.perf_counter() - t0
    return {"wall_s": round(wall, 2), "frames": int(n_frames), "iterations": int(result.fit.iterations),
            "simulations": int(result.fit.evaluations), "batched_launches": int(result.fit.batches), "substeps": int(result.substeps), "true_youngs_modulus": truth.youngs_modulus,
            "fitted_youngs_modulus": result.material.youngs_modulus,
            "relative_error": abs(result.material.youngs_modulus / truth.youngs_modulus - 1.0)}


def driver_version(device):
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=20).stdout.strip().splitlines()
        if out:
            return out[0].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        import warp as wp

        return ".".join(str(x) for x in wp.context.runtime.driver_version)
    except Exception:
        return None


def raster_bench(device, n, width, height, repeats):
    import warp as wp

    from bench_raster import _timed, output_gradients, scene
    from solver.gaussians import Gaussians, render, render_backward

    params, cam = scene(n, width, height)
    g = Gaussians.from_numpy(**params, device=device)
    d_color, d_alpha = output_gradients(width, height, device)
    with wp.ScopedDevice(device):
        render_backward(render(g, cam), d_color, d_alpha)  # warm-up: compile/load
        fwd = _timed(lambda: render(g, cam), repeats)
        both = _timed(lambda: render_backward(render(g, cam), d_color, d_alpha), repeats)
    return {"gaussians": n, "width": width, "height": height, "render_ms_per_frame": round(fwd, 3),
            "forward_backward_ms_per_frame": round(both, 3), "render_fps": round(1e3 / fwd, 2)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(HERE / "results"))
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--tiny", action="store_true", help="small settings: checks the script's logic on CPU")
    ap.add_argument("--frames", type=int, default=8, help="simulated frames (the first --warmup are not timed)")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--hbm-gbps", type=float, default=None, help="override the HBM bandwidth used for the floor")
    ap.add_argument("--skip", default="", help="comma list of parts to skip: variants,dense,profile,fit,raster,agreement")
    ap.add_argument("--fit-frames", type=int, default=25, help="frames of the timed physics fit (issue 6/10)")
    # the CUDA defaults since 2026-12-21 (fused_stress, check_every 0, block_list with
    # growth_factor 1.3) each turned off, then the opt-ins (measured no better on an H100 on
    # 2026-12-21, bench/GPU_NOTES.md)
    # and the levers of 2026-12-21 night (overlap_prepare, first_box_headroom, stencil_lanes 8,
    # recenter_every 40: CUDA defaults), with fused_stress=1 (= the default) as a control of the
    # noise between runs; first the CUDA defaults of 2026-12-22 (chain_launches,
    # pipeline_frames) turned off, alone and together
    ap.add_argument("--variants", default="chain_launches=0;pipeline_frames=0;chain_launches=0,pipeline_frames=0;fused_stress=1;overlap_prepare=0;stencil_lanes=8;gather_prefetch=1;recenter_every=10;"
                    "fused_stress=0;check_every=50;block_list=0,growth_factor=1.1",
                    help="';'-separated SolverConfig overrides (key=value,...) timed against the default on the box grid")
    ap.add_argument("--config", default="",
                    help="SolverConfig overrides (key=value,...) of the headline run (recorded in settings): to time a "
                         "setting over all frames, e.g. one that acts only in later frames")
    ap.add_argument("--profile-variants", default="",
                    help="';'-separated SolverConfig overrides whose per-kernel profile is taken too")
    args = ap.parse_args()
    skip = set(filter(None, args.skip.split(",")))

    import warp as wp

    wp.config.quiet = True
    wp.init()
    dev = wp.get_device(args.device)
    t_all = time.perf_counter()
    rec = benchmeta.machine(str(dev))
    rec["card"] = dev.name if dev.is_cuda else rec.get("cpu")
    rec["driver"] = driver_version(dev) if dev.is_cuda else None
    rec["warp_version"] = wp.config.version
    rec["benchmark"] = "gpu"
    rec["tiny"] = bool(args.tiny)

    # --tiny simulates the 720-vertex skirt instead of the dress (CPU: the dress needs 310 substeps)
    dress = load("skirt" if args.tiny else "dress")
    extent = float((dress["vertices"].max(0) - dress["vertices"].min(0)).max())
    if args.tiny:
        dx, substeps, n_frames, warm, dense_n = extent / 20, 1, 2, 1, 40
        raster = (5_000, 160, 90, 2)
    else:
        dx, substeps, n_frames, warm, dense_n = extent / 100, 400, args.frames, args.warmup, 200
        raster = (100_000, 1920, 1080, 20)
    settings = {"garment": ("skirt" if args.tiny else "dress") + " (bench/data/gpu_scene.npz)", "garment_vertices": int(len(dress["vertices"])),
                "garment_faces": int(len(dress["faces"])), "body_faces": int(len(dress["body_faces"])),
                "garment_extent_m": round(extent, 4), "dx": dx, "substeps_requested": substeps, "fps": dress["fps"],
                "frames": n_frames, "warmup_frames": warm, "materials": "GarmentMaterial() defaults", "check_depth": True}
    rec["settings"] = settings
    rec.update(dx=dx, substeps=substeps, garment_vertices=settings["garment_vertices"])
    print("settings", json.dumps(settings), flush=True)

    # 1. moving-box grid (the default), warm-up run first (kernel compilation), then timed
    headline = None
    if args.config:
        from solver.mpm import SolverConfig

        settings["config"] = parse_overrides(args.config)
        headline = SolverConfig(**settings["config"])
    simulate(dress, dx, substeps, dev, 1, config=headline)
    r = simulate(dress, dx, substeps, dev, n_frames, config=headline)
    box = frame_stats(r, warm)
    rec["box"] = box
    rec["sim_ms_per_frame"] = box["sim_ms_per_frame"]
    rec["substeps_taken"] = int(max(r.substeps))
    print("box", json.dumps(box), flush=True)

    # 1b. solver settings timed side by side against the default on the same scene, same run
    variants = [v for v in args.variants.split(";") if v.strip()]
    if variants and "variants" not in skip:
        from solver.mpm import SolverConfig

        sweep = []
        for spec in variants:
            kwargs = parse_overrides(spec)
            cfg = SolverConfig(**kwargs)
            try:
                simulate(dress, dx, substeps, dev, 1, config=cfg)
            except ValueError as err:  # a setting this device does not take (gather_block=32 on a CPU)
                sweep.append({"config": kwargs, "not_run": str(err)})
                print("variant", json.dumps(sweep[-1]), flush=True)
                continue
            rv = simulate(dress, dx, substeps, dev, min(n_frames, warm + 4), config=cfg)
            st = frame_stats(rv, warm)
            k = rv.positions.shape[1]
            # the default over the same frames (later frames of the dress cost more)
            same = 1e3 * float(np.mean(np.asarray(r.timing["frame_s"])[warm:len(rv.timing["frame_s"])]))
            sweep.append({"config": kwargs, "sim_ms_per_frame": st["sim_ms_per_frame"],
                          "default_sim_ms_same_frames": round(same, 3),
                          "substep_loop_ms_per_frame": st["substep_loop_ms_per_frame"], "success": st["success"],
                          "collider_samples_splatted_max": st["collider_samples_splatted_max"], "frames": k - 1,
                          "frames_ahead": st["frames_ahead"], "ahead_misses": st["ahead_misses"],
                          "graph_chained_edges": st["graph_chained_edges"],
                          "max_vertex_diff_vs_default_m": float(np.abs(rv.positions - r.positions[:, :k]).max())})
            print("variant", json.dumps(sweep[-1]), flush=True)
        rec["variants"] = sweep

    # 2. floor from bytes moved per substep
    bw = args.hbm_gbps * 1e9 if args.hbm_gbps else next((b for name, b in HBM if name in (dev.name or "")), 3.35e12)
    fl = floor_estimate(dress, r, dx, rec["substeps_taken"], bw)
    rec["floor"] = fl
    rec["floor_ms_per_frame"] = fl["floor_ms_per_frame"]
    rec["floor_formula"] = fl["formula"]
    print("floor", json.dumps(fl), flush=True)

    # 3. dense fixed cube (the reference layout), same scene and settings, in the same run
    if "dense" not in skip:
        from solver.mpm import SolverConfig

        lo_b = np.minimum(dress["vertices"].min(0), dress["body_frames"][:n_frames + 1].reshape(-1, 3).min(0))
        hi_b = np.maximum(dress["vertices"].max(0), dress["body_frames"][:n_frames + 1].reshape(-1, 3).max(0))
        centre = 0.5 * (dress["vertices"].min(0) + dress["vertices"].max(0))
        half = 0.5 * dense_n * dx
        lo = np.floor((centre - half) / dx) * dx  # on the dx lattice, like the moving box's origin
        hi = lo + (dense_n - 1e-3) * dx  # dense_n cells, dense_n + 1 nodes a side (no float round-up)
        cfg = SolverConfig(dense_box=(tuple(lo), tuple(hi)))
        simulate(dress, dx, substeps, dev, 1, config=cfg)
        rd = simulate(dress, dx, substeps, dev, n_frames, config=cfg)
        dense = frame_stats(rd, warm)
        dense["cube"] = f"{dense_n}^3 cells"
        dense["covers_body_box"] = bool(np.all(lo <= lo_b) and np.all(hi >= hi_b))
        dense["max_vertex_diff_vs_box_m"] = float(np.abs(rd.positions - r.positions).max())
        rec["dense"] = dense
        rec["dense_sim_ms_per_frame"] = dense["sim_ms_per_frame"]
        rec["dense_over_box"] = round(dense["sim_ms_per_frame"] / max(box["sim_ms_per_frame"], 1e-9), 2)
        print("dense", json.dumps(dense), flush=True)

    # 3b. where a substep's time goes: one frame without graphs, per-kernel device time
    if "profile" not in skip and dev.is_cuda:
        from solver.mpm import SolverConfig

        prof = kernel_profile(dress, dx, substeps, dev, SolverConfig(cuda_graphs=False))
        rec["kernel_profile"] = prof
        print("profile", json.dumps(prof["top"][:12]), flush=True)
        rec["kernel_profile_variants"] = []
        for spec in filter(str.strip, args.profile_variants.split(";")):
            kwargs = parse_overrides(spec)
            try:
                prof_v = kernel_profile(dress, dx, substeps, dev, SolverConfig(cuda_graphs=False, **kwargs))
            except Exception as err:  # keep the run's other figures
                rec["kernel_profile_variants"].append({"config": kwargs, "error": repr(err)})
                print("profile", json.dumps(kwargs), "failed:", repr(err), flush=True)
                continue
            rec["kernel_profile_variants"].append({"config": kwargs, **prof_v})
            print("profile", json.dumps(kwargs), json.dumps(prof_v["top"][:12]), flush=True)

    # 3c. the physics fit of this garment (issue 6 item 7, issue 10 item 2): fitting stage's
    # solver.fit.fit_garment_physics on --fit-frames frames whose "tracked" meshes come from
    # our own solver at a known E (the self-check set-up), wall time from start to result.
    if "fit" not in skip:
        rec["fit"] = fit_bench(dress, dx, substeps, dev, 4 if args.tiny else args.fit_frames,
                               iterations=2 if args.tiny else 8)
        rec["fit_wall_s"] = rec["fit"]["wall_s"]
        print("fit", json.dumps(rec["fit"]), flush=True)

    # 4. rasterizer (bench/bench_raster.py's scene): 100k Gaussians at 1920x1080
    if "raster" not in skip:
        rr = raster_bench(dev, *raster)
        rec["raster"] = rr
        rec["render_fps_1080p_100k"] = rr["render_fps"] if not args.tiny else None
        rec["render_ms_1080p_100k"] = rr["render_ms_per_frame"] if not args.tiny else None
        rec["train_step_ms_1080p_100k"] = rr["forward_backward_ms_per_frame"] if not args.tiny else None
        print("raster", json.dumps(rr), flush=True)

    # 5. CPU vs this device on a small case (the demo skirt, dx = 4 cm, CFL substeps, 3 frames)
    if "agreement" not in skip:
        skirt = load("skirt")
        a = simulate(skirt, 0.04, 1, "cpu", 3)
        b = simulate(skirt, 0.04, 1, dev, 3)
        diff = float(np.abs(a.positions - b.positions).max())
        rec["agreement"] = {"case": "skirt 720 vertices, dx 0.04, CFL substeps, 3 frames", "substeps": a.substeps.tolist(),
                            "max_vertex_diff_m": diff, "tolerance_m": AGREEMENT_TOL_M, "pass": diff <= AGREEMENT_TOL_M,
                            "cpu_success": bool(a.success.all()), "device_success": bool(b.success.all())}
        print("agreement", json.dumps(rec["agreement"]), flush=True)

    rec["bench_wall_s"] = round(time.perf_counter() - t_all, 1)
    card = re.sub(r"[^A-Za-z0-9]+", "-", str(rec["card"] or "unknown")).strip("-").lower()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"gpu-{card}{'-tiny' if args.tiny else ''}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(rec, indent=2, sort_keys=True, default=str) + "\n")
    os.replace(tmp, path)
    print(json.dumps({k: rec.get(k) for k in ("card", "sim_ms_per_frame", "dense_sim_ms_per_frame", "floor_ms_per_frame",
                                              "render_fps_1080p_100k", "substeps_taken")}))
    print(path)


if __name__ == "__main__":
    main()
