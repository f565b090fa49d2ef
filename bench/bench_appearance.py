"""Appearance training and rendering at the demo's size on one device.

    python bench/bench_appearance.py [--device cpu] [--iterations 600] [--width 128] [--frames 4]

Scene: `make_scene(garment="skirt")` (full resolution), 8 ring cameras, training frames spread
over the train clip, targets rendered from known Gaussians with a surface colour pattern
darkened by ambient occlusion (solver/gaussians/synthetic.py; no Blender here). Trains the
shadow model (and, with --ablation, the no-shadow one) with the fit_appearance stage's
defaults; then times a rendered frame (bind + occlusion features + shading + rasterize + colour
correction) from one capture camera on a held-out test-clip frame and reports its PSNR.
Prints one JSON object and writes it, with the machine record, to
bench/results/appearance-<device>.json (bench/benchmeta.py).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--iterations", type=int, default=600)
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=None)
    ap.add_argument("--frames", type=int, default=4, help="training frames")
    ap.add_argument("--frames-per-clip", type=int, default=48)
    ap.add_argument("--body-faces", type=int, default=4000)
    ap.add_argument("--ablation", action="store_true", help="also train without shadowing")
    ap.add_argument("--test-frames", type=int, default=3, help="held-out test-clip frames for PSNR")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    height = args.height or args.width

    wp.config.quiet = True
    wp.config.log_level = getattr(wp, "LOG_WARNING", 30)
    wp.init()
    device = wp.get_device(args.device)
    from solver.gaussians.losses import psnr
    from solver.gaussians.synthetic import ground_truth_images, solver_camera
    from solver.gaussians.train import TrainConfig, TrainingData, fit_appearance
    from stages.capture import make_cameras, make_scene

    scene = make_scene("skirt", frames_per_clip=args.frames_per_clip)
    train = scene.clip_frames("train")
    test = scene.clip_frames("test")
    train_idx = np.linspace(train.start, train.stop - 1, args.frames).round().astype(int)
    test_idx = np.linspace(test.start, test.stop - 1, args.test_frames).round().astype(int)
    garment = scene.kinematic_garment_frames()
    nb = len(scene.body.faces)
    faces = np.concatenate([scene.body.faces, scene.garment.faces + scene.body_frames.shape[1]])
    idx = np.concatenate([train_idx, test_idx])
    verts = np.concatenate([scene.body_frames[idx], garment[idx]], axis=1)
    cams = make_cameras(8, width=args.width, height=height)
    t0 = time.perf_counter()
    images, masks = ground_truth_images(verts, faces, cams, device=str(device))
    gt_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    sub = np.sort(rng.choice(nb, min(args.body_faces, nb), replace=False))
    carry = np.concatenate([sub, np.arange(nb, len(faces))])
    offset = np.concatenate([np.full(len(sub), 0.5 * np.log(nb / len(sub))), np.zeros(len(faces) - nb)])
    ntr = len(train_idx)
    data = TrainingData([solver_camera(c) for c in cams], images[:, :ntr], masks[:, :ntr], verts[:ntr], faces, carry, offset)

    out = {"device": str(device), "card": device.name, "width": args.width, "height": height,
           "cameras": len(cams), "train_frames": ntr, "iterations": args.iterations,
           "garment_vertices": int(garment.shape[1]), "garment_faces": int(len(scene.garment.faces)),
           "body_faces": nb, "body_faces_with_gaussians": int(len(sub)), "target_render_s": round(gt_s, 2),
           "test_frames": [int(i) for i in test_idx]}
    runs = [True] + ([False] if args.ablation else [])
    for shadow in runs:
        cfg = TrainConfig(iterations=args.iterations, shadow=shadow)
        model, hist = fit_appearance(data, cfg, device=str(device))
        key = "" if shadow else "_no_shadow"
        out["train_wall_s" + key] = round(hist["wall_s"], 2)
        out["gaussians" + key] = int(model.count)
        out["train_psnr_fg_last20" + key] = round(float(np.nanmean(hist["psnr"][-20:])), 2)
        # Held-out test-clip frames, every camera, masked images over black (as eval_appearance).
        ps = []
        for ti in range(ntr, len(idx)):
            g = model.gaussians(verts[ti], faces, str(device))
            for ci, cam in enumerate(data.cameras):
                rgb, _ = model.render(verts[ti], faces, cam, ci, device=str(device), gaussians=g)
                gt = images[ci, ti] / 255.0 * masks[ci, ti][..., None]
                ps.append(psnr(rgb, gt))
        out["test_psnr" + key] = round(float(np.mean(ps)), 2)
        v = verts[-1]
        if shadow:
            cam = data.cameras[0]
            model.render(v, faces, cam, 0, device=str(device))  # warm
            wp.synchronize()
            t = time.perf_counter()
            for _ in range(args.repeats):
                model.render(v, faces, cam, 0, device=str(device))
            wp.synchronize()
            out["render_ms_per_frame"] = round((time.perf_counter() - t) / args.repeats * 1e3, 1)
            g = model.gaussians(v, faces, str(device))
            t = time.perf_counter()
            for _ in range(args.repeats):
                model.render(v, faces, cam, 0, device=str(device), gaussians=g)
            wp.synchronize()
            out["render_ms_per_view_posed"] = round((time.perf_counter() - t) / args.repeats * 1e3, 1)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import benchmeta

    record = dict(benchmeta.machine(str(device)), benchmark="appearance", **out)
    print(json.dumps(record))
    benchmeta.write(f"appearance-{str(device).replace(':', '')}", record)


if __name__ == "__main__":
    main()
