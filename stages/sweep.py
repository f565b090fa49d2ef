"""Parameter sweeps: many garment simulations spread over workers (not a stage).

A sweep is a list of material variants of one garment on one body motion. Variants are grouped
into batches that run as one batched launch (the solver simulates a batch's instances
together); batches are independent tasks, run in this process or on a Dask cluster, one per
worker slot (a GPU worker each, on a GPU farm).
"""
from __future__ import annotations

import itertools
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class SweepScene:
    rest: np.ndarray
    faces: np.ndarray
    attachment: tuple
    body_faces: np.ndarray
    body_frames: np.ndarray
    fps: float
    tracked: np.ndarray | None = None
    start: np.ndarray | None = None


def scene_from_ingest(ingest_dir: Path, motion: str = "capture:test", frames: int = 0,
                      train_clip: str = "train") -> SweepScene:
    from stages.ingest import load_ingested
    from stages.motion import attachment_of, garment_rest, load_motion

    cap = load_ingested(Path(ingest_dir))
    m = load_motion(cap, {"name": "sweep", "source": motion}, {}, train_clip, frames)
    return SweepScene(garment_rest(cap, train_clip), cap["garment_faces"], attachment_of(cap),
                      cap["body_faces"], m.body_frames, m.fps, m.tracked, m.garment_start)


def grid(**values) -> list[dict]:
    """All combinations: grid(youngs_modulus=[1e5, 1e6], density=[200, 300]) -> 4 dicts."""
    names = sorted(values)
    return [dict(zip(names, combo)) for combo in itertools.product(*(values[n] for n in names))]


def run_batch(scene: SweepScene, variants: list[dict], dx: float, substeps: int, device: str) -> list[dict]:
    """One batched simulation of several material variants; returns one record per variant."""
    from solver.metrics import sequence_metrics
    from solver.mpm import GarmentMaterial, simulate_garment

    materials = [GarmentMaterial().replace(**v) for v in variants]
    started = time.perf_counter()
    result = simulate_garment(scene.rest, scene.faces, scene.attachment, scene.body_faces, scene.body_frames,
                              scene.fps, materials, dx=dx, substeps=substeps, device=device,
                              initial_vertices=scene.start,
                              resolve_initial_penetration=True)
    wall = time.perf_counter() - started
    records = []
    for b, variant in enumerate(variants):
        record = {"variant": variant, "ok": bool(result.ok[b].all()), "batch_wall_s": wall,
                  "batch_size": len(variants), "device": device,
                  "final_positions_checksum": float(np.abs(result.positions[b, -1]).sum())}
        if scene.tracked is not None:
            m = sequence_metrics(result.positions[b], scene.tracked, scene.faces, n_samples=5000)
            record.update(cd_x1e3=m["cd_x1e3"], fscore=m["fscore"])
        records.append(record)
    return records


def run_sweep(scene: SweepScene, variants: list[dict], dx: float, substeps: int, device: str = "cpu",
              batch_size: int = 4, client=None, progress=None) -> dict:
    """Run every variant; with a Dask ``client`` each batch is a task on the cluster."""
    batches = [variants[i:i + batch_size] for i in range(0, len(variants), batch_size)]
    started = time.perf_counter()
    results: list[dict] = []
    if client is None:
        for i, batch in enumerate(batches):
            results += run_batch(scene, batch, dx, substeps, device)
            if progress:
                progress(i + 1, len(batches))
    else:
        resources = {"GPU": 1} if device.startswith("cuda") else None
        scattered = client.scatter(scene, broadcast=True)
        futures = [client.submit(run_batch, scattered, batch, dx, substeps, device, resources=resources,
                                 pure=False) for batch in batches]
        for i, future in enumerate(futures):
            results += future.result()
            if progress:
                progress(i + 1, len(batches))
    return {"variants": len(variants), "batches": len(batches), "batch_size": batch_size,
            "wall_s": time.perf_counter() - started, "results": results,
            "executor": "dask" if client is not None else "local"}


def write_json(path: Path, record: dict) -> None:
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(record, indent=2, default=float))
    tmp.replace(path)
