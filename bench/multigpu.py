"""Multi-GPU scaling: batch bakes and a fitting sweep over one Dask worker per GPU.

    PYTHONPATH=. python bench/multigpu.py --out bench/results            # all GPUs of the host
    PYTHONPATH=. python bench/multigpu.py --gpus 1 --workers-per-gpu 2   # two workers sharing one GPU
    PYTHONPATH=. python bench/multigpu.py --device cpu --tiny            # logic check, no GPU

Each worker is a Dask Nanny pinned to one GPU with CUDA_VISIBLE_DEVICES (so its code always
says device "cuda:0") and advertises a `GPU` resource; tasks ask for one. NVLink multicast
stays off (NCCL_NVLS_ENABLE=0) — nothing here uses NCCL, but it is set for whatever does.
A "bake" here is the GPU part of one: the garment simulation of one shot (the dress scene of
bench/data/gpu_scene.npz, ≥ 10k vertices, ≥ 10k-face body) with its own material; USD writing
happens on the host and is timed by bench/bench_usd_bake.py. The sweep is batched simulations
of material variants (stages/sweep.py's task shape). Scaling efficiency = T(1 worker) /
(W · T(W workers)), measured in the same call; results are compared to the 1-worker run.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))
import benchmeta  # noqa: E402

SCENE = HERE / "data" / "gpu_scene.npz"
AGREEMENT_TOL_M = 1.0e-3


def load_scene(prefix: str) -> dict:
    d = np.load(SCENE, allow_pickle=False)
    g = {k[len(prefix) + 1:]: d[k] for k in d.files if k.startswith(prefix + "_")}
    g["attachment"] = (g["att_vertex"], g["att_face"], g["att_bary"])
    g["fps"] = float(g["fps"])
    return g


def simulate_task(prefix: str, variants: list[dict], frames: int, dx: float, substeps: int, device: str) -> dict:
    """One batched simulation on this worker's GPU (or the CPU)."""
    import warp as wp

    wp.config.quiet = True
    from solver.mpm import GarmentMaterial, simulate_garment

    scene = load_scene(prefix)
    materials = [GarmentMaterial().replace(**v) for v in variants]
    t0 = time.perf_counter()
    r = simulate_garment(scene["vertices"], scene["faces"], scene["attachment"], scene["body_faces"],
                         scene["body_frames"][:frames + 1], scene["fps"], materials, dx, substeps, device=device,
                         check_depth=False)
    return {"wall_s": time.perf_counter() - t0, "ok": r.ok.all(axis=1).tolist(),
            "final": r.positions[:, -1].astype(np.float32), "worker_gpu": os.environ.get("CUDA_VISIBLE_DEVICES"),
            "pid": os.getpid()}


def start_cluster(gpus: int, workers_per_gpu: int, device: str):
    from distributed import Client, Nanny, Scheduler, SpecCluster

    workers = {}
    for g in range(gpus):
        for k in range(workers_per_gpu):
            env = {"NCCL_NVLS_ENABLE": "0", "PYTHONPATH": os.environ.get("PYTHONPATH", str(HERE.parent))}
            if device.startswith("cuda"):
                env["CUDA_VISIBLE_DEVICES"] = str(g)
            workers[f"gpu{g}-{k}"] = {"cls": Nanny, "options": {"nthreads": 1, "resources": {"GPU": 1},
                                                                 "env": env}}
    cluster = SpecCluster(scheduler={"cls": Scheduler, "options": {"dashboard_address": None}}, workers=workers)
    return cluster, Client(cluster)


def run_jobs(client, jobs: list[tuple], device: str) -> tuple[float, list]:
    # Warm every worker first (kernel compile / module load), so the timing is steady state.
    client.run(lambda: __import__("solver.mpm"))
    t0 = time.perf_counter()
    futures = [client.submit(simulate_task, *job, device, resources={"GPU": 1}, pure=False) for job in jobs]
    results = client.gather(futures)
    return time.perf_counter() - t0, results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gpus", type=int, default=0, help="GPUs to use (0 = all)")
    ap.add_argument("--workers-per-gpu", type=int, default=1)
    ap.add_argument("--bakes", type=int, default=8)
    ap.add_argument("--sweep-variants", type=int, default=8)
    ap.add_argument("--sweep-batch", type=int, default=4)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--substeps", type=int, default=400)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--tiny", action="store_true", help="skirt scene, coarse grid (a CPU logic check)")
    ap.add_argument("--out", type=Path, default=HERE / "results")
    args = ap.parse_args()

    prefix = "skirt" if args.tiny else "dress"
    scene = load_scene(prefix)
    extent = float(np.ptp(scene["vertices"], axis=0).max())
    dx = 0.05 if args.tiny else extent / 100.0
    substeps = 20 if args.tiny else args.substeps
    frames = 2 if args.tiny else args.frames
    if args.device.startswith("cuda"):
        import warp as wp

        wp.config.quiet = True
        wp.init()
        available = wp.get_cuda_device_count()
        gpus = args.gpus or available
        if gpus > available:
            raise SystemExit(f"asked for {gpus} GPUs, {available} present")
    else:
        gpus = args.gpus or 1
    logE = np.linspace(5.5, 6.5, max(args.bakes, 1))
    bakes = [(prefix, [{"youngs_modulus": float(10 ** e)}], frames, dx, substeps) for e in logE[:args.bakes]]
    sweep_variants = [{"youngs_modulus": float(10 ** e)} for e in np.linspace(5.0, 7.0, args.sweep_variants)]
    sweep = [(prefix, sweep_variants[i:i + args.sweep_batch], frames, dx, substeps)
             for i in range(0, len(sweep_variants), args.sweep_batch)]

    configs = [(1, 1)] + ([(gpus, args.workers_per_gpu)] if (gpus, args.workers_per_gpu) != (1, 1) else [])
    runs = {}
    for n_gpu, per_gpu in configs:
        cluster, client = start_cluster(n_gpu, per_gpu, args.device)
        try:
            bake_wall, bake_results = run_jobs(client, bakes, args.device)
            sweep_wall, sweep_results = run_jobs(client, sweep, args.device)
        finally:
            client.close()
            cluster.close()
        runs[(n_gpu, per_gpu)] = {"bake_wall_s": bake_wall, "sweep_wall_s": sweep_wall,
                                  "bake_results": bake_results, "sweep_results": sweep_results}

    base = runs[(1, 1)]
    record = dict(benchmeta.machine(args.device), benchmark="multigpu", scene=prefix,
                  garment_vertices=int(len(scene["vertices"])), body_faces=int(len(scene["body_faces"])),
                  dx=dx, substeps=substeps, frames=frames, bakes=len(bakes), sweep_variants=len(sweep_variants),
                  sweep_batch=args.sweep_batch, gpus=gpus, workers_per_gpu=args.workers_per_gpu, runs=[])
    for (n_gpu, per_gpu), run in runs.items():
        workers = n_gpu * per_gpu
        diffs = [float(np.abs(a["final"] - b["final"]).max())
                 for a, b in zip(run["bake_results"] + run["sweep_results"], base["bake_results"] + base["sweep_results"])]
        record["runs"].append({
            "gpus": n_gpu, "workers": workers, "bake_wall_s": round(run["bake_wall_s"], 3),
            "per_bake_s": round(run["bake_wall_s"] / len(bakes), 3), "sweep_wall_s": round(run["sweep_wall_s"], 3),
            "bake_efficiency": round(base["bake_wall_s"] / (workers * run["bake_wall_s"]), 3),
            "sweep_efficiency": round(base["sweep_wall_s"] / (workers * run["sweep_wall_s"]), 3),
            "bake_speedup": round(base["bake_wall_s"] / run["bake_wall_s"], 3),
            "all_ok": all(all(r["ok"]) for r in run["bake_results"] + run["sweep_results"]),
            "max_diff_vs_1_worker_m": max(diffs), "agrees": max(diffs) <= AGREEMENT_TOL_M,
            "workers_seen": sorted({str(r["worker_gpu"]) for r in run["bake_results"]}),
        })
    name = f"multigpu-{(record.get('card') or args.device).replace(' ', '_')}-{gpus}x{args.workers_per_gpu}"
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"{name}.json"
    path.write_text(json.dumps(record, indent=2, default=float) + "\n")
    print(json.dumps(record, indent=2, default=float))
    print("wrote", path)


if __name__ == "__main__":
    main()
