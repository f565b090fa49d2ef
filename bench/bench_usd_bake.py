"""Time usd_io.write_bake for a 300-frame bake of a 20k-vertex garment (issue 4: <= 1 s).

Prints one JSON object (medians over --repeats runs, and every run) with these figures:
  garment_only              points, normals, velocities given (what the target is about);
  garment_and_splats        plus --splats (20k) time-sampled garment splats per frame
                            (positions, orientations, scales, extent);
  garment_and_splats_clips  the same written as value clips of --clip-frames frames;
  normals_computed          garment only, normals left to usd_io's numpy fallback (shows why
                            the bake stage should pass the solver's normals);
  splat_posing              what the bake stage does before writing: the fitted Gaussians
                            posed on every frame (stages.bake.splat_frames -> render's
                            posed_gaussians, Warp on the CPU), --splats Gaussians on the garment.

    .venv/bin/python bench/bench_usd_bake.py [--frames 300] [--vertices 20000] [--splats 20000] [--repeats 5]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import usd_io  # noqa: E402


def grid_garment(vertex_count: int):
    side = int(round(np.sqrt(vertex_count)))
    u, v = np.meshgrid(np.linspace(0, 1, side), np.linspace(0, 1, side))
    rest = np.stack([u.ravel() - 0.5, 1.0 - 0.8 * v.ravel(), np.zeros(side * side)], axis=1).astype(np.float32)
    i, j = np.meshgrid(np.arange(side - 1), np.arange(side - 1), indexing="ij")
    a = (i * side + j).ravel()
    faces = np.concatenate([np.stack([a, a + side, a + 1], 1), np.stack([a + 1, a + side, a + side + 1], 1)])
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    return rest, faces.astype(np.int32), uv


def make_asset(folder: Path, rest, faces, uv, fps):
    attached = np.arange(int(np.sqrt(len(rest))))  # the top row follows the body
    garment = usd_io.write_garment(
        folder / "garment.usdc", rest_points=rest, faces=faces, uv=uv, attachment_vertex_ids=attached,
        attachment_body_face_ids=np.zeros(len(attached), np.int32),
        attachment_barycentrics=np.tile([1.0, 0.0, 0.0], (len(attached), 1)), fps=fps, provenance={"bench": True},
    )
    # The bake does not read the body; a one-triangle body keeps the asset valid and small.
    body = usd_io.write_body_mesh_sequence(
        folder / "body.usdc", vertices=np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], np.float32),
        faces=[[0, 1, 2]], fps=fps,
    )
    return usd_io.write_asset(folder / "asset.usda", body_path=body, garment_path=garment, fps=fps)


def posing_model(faces: np.ndarray, splat_count: int, body_faces: int, rng):
    """An AppearanceModel with `splat_count` Gaussians on random garment faces (face ids
    after the body's `body_faces`), as fit_appearance would leave it (no shading)."""
    from solver.gaussians.train import AppearanceModel

    quats = rng.standard_normal((splat_count, 4)).astype(np.float32)
    params = {
        "face_ids": (body_faces + rng.integers(0, len(faces), splat_count)).astype(np.int32),
        "offsets": rng.normal(0, 0.2, (splat_count, 3)).astype(np.float32),
        "log_scales": rng.uniform(-3, -1, (splat_count, 3)).astype(np.float32),
        "quats": quats / np.linalg.norm(quats, axis=1, keepdims=True),
        "opacity_logits": np.zeros(splat_count, np.float32),
        "sh": np.zeros((splat_count, 1, 3), np.float32),
    }
    return AppearanceModel(params, None, np.eye(3)[None], np.zeros((1, 3)))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--vertices", type=int, default=20000)
    parser.add_argument("--splats", type=int, default=20000)
    parser.add_argument("--clip-frames", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    fps = 25.0
    rest, faces, uv = grid_garment(args.vertices)
    rng = np.random.default_rng(0)
    wave = np.sin(np.linspace(0, 2 * np.pi, args.frames))[:, None, None].astype(np.float32)
    points = rest[None] + 0.05 * wave * rng.standard_normal((1,) + rest.shape).astype(np.float32)
    normals = np.broadcast_to(np.array([0, 0, 1], np.float32), points.shape).copy()
    velocities = np.gradient(points, 1.0 / fps, axis=0).astype(np.float32)

    # The bake stage's input to write_bake: the Gaussians posed per frame (also timed below).
    import warp as wp

    from stages.bake import splat_frames

    wp.config.quiet = True
    body_vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float64)
    model = posing_model(faces, args.splats, 1, rng)
    cap = {"body_faces": np.array([[0, 1, 2]]), "garment_faces": faces}
    body = np.broadcast_to(body_vertices, (args.frames, 3, 3))
    posing_timings = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        posed = splat_frames(model, cap, body, points, num_body_faces=1)
        posing_timings.append(time.perf_counter() - start)
    splats = posed["garment"]
    splat_count = splats.positions.shape[1]

    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        asset = make_asset(folder, rest, faces, uv, fps)
        results = {}
        with_splats = {"garment_normals": normals, "splats": {"garment": splats}}
        cases = (
            ("garment_only", {"garment_normals": normals}, args.repeats),
            ("garment_and_splats", with_splats, args.repeats),
            ("garment_and_splats_clips", dict(with_splats, clip_frames=args.clip_frames), args.repeats),
            ("normals_computed", {"garment_faces": faces}, 1),
        )
        for label, kwargs, repeats in cases:
            timings = []
            for repeat in range(repeats):
                bake_dir = folder / "bake" / f"{label}{repeat}"
                start = time.perf_counter()
                cache, shot = usd_io.write_bake(
                    bake_dir, asset_path=asset, fps=fps, garment_points=points, garment_velocities=velocities, provenance={"bench": label}, **kwargs,
                )
                timings.append(time.perf_counter() - start)
                size = sum(p.stat().st_size for p in bake_dir.rglob("*.usd?"))
                if repeat + 1 < repeats:
                    # Drop earlier repeats: gigabytes of dirty pages would throttle later writes.
                    shutil.rmtree(bake_dir)
            # Not timed: the last shot must also pass validation, or the speed means nothing.
            errors = [str(issue) for issue in usd_io.validation_errors(shot)]
            results[label] = {"seconds_median": float(np.median(timings)), "seconds_best": min(timings),
                              "seconds_all": timings, "cache_bytes": size, "validation_errors": errors}
        results["splat_posing"] = {"seconds_median": float(np.median(posing_timings)), "seconds_best": min(posing_timings),
                                   "seconds_all": posing_timings, "device": "cpu"}
    record = {
        "benchmark": "usd_io.write_bake",
        "frames": args.frames,
        "garment_vertices": len(rest),
        "garment_splats": splat_count,
        "clip_frames": args.clip_frames,
        "target_seconds": 1.0,
        "results": results,
        "meets_target": results["garment_only"]["seconds_median"] <= 1.0 and not results["garment_only"]["validation_errors"],
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
    }
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import benchmeta

    record.update(benchmeta.machine("cpu"))
    print(json.dumps(record, indent=2))
    print("wrote", benchmeta.write("usd-bake-cpu", record))


if __name__ == "__main__":
    main()
