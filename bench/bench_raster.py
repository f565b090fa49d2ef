"""Rasterizer timing: forward and forward+backward per frame for random Gaussians.

    python bench/bench_raster.py --device cpu --gaussians 10000 --width 256 --height 256

Prints one JSON object. Times are wall-clock per frame after a warm-up, device synchronised.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import warp as wp

from solver.gaussians import Camera, Gaussians, render, render_backward


def scene(n: int, width: int, height: int, seed: int = 0):
    """A splat cloud filling the view ~3 m away, scales like a fitted avatar's at this count."""
    rng = np.random.default_rng(seed)
    f = 1.2 * width
    cam = Camera.look_at([0, 0, 0], [0, 0, 1], [0, -1, 0], f, f, width, height)
    depth = rng.uniform(2.5, 3.5, n)
    half_w, half_h = 0.5 * width / f, 0.5 * height / f
    means = np.stack([rng.uniform(-half_w, half_w, n) * depth, rng.uniform(-half_h, half_h, n) * depth, depth], -1)
    # Mean splat footprint ~ (image area / n) * 4 so each pixel sees a handful of layers.
    footprint = np.sqrt(4.0 * width * height / n) / f * 3.0
    params = dict(
        means=means,
        quats=rng.normal(size=(n, 4)),
        log_scales=np.log(footprint * rng.uniform(0.3, 1.0, (n, 3))),
        opacity_logits=rng.normal(0.0, 1.0, n),
        sh=rng.normal(size=(n, 16, 3)) * 0.2,
    )
    return params, cam


def output_gradients(width: int, height: int, device):
    """The fixed upstream gradients (random colour, zero alpha) every raster bench backpropagates."""
    d_color = wp.array(np.random.default_rng(1).normal(size=(height, width, 3)).astype(np.float32),
                       dtype=wp.vec3, device=device)
    return d_color, wp.zeros((height, width), dtype=float, device=device)


def _timed(fn, repeats: int) -> float:
    wp.synchronize()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    wp.synchronize()
    return (time.perf_counter() - t0) / repeats * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--gaussians", type=int, default=10_000)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--height", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--write", action="store_true", help="also write bench/results/raster-<device>.json")
    args = ap.parse_args()

    wp.config.quiet = True
    wp.init()
    device = wp.get_device(args.device)
    params, cam = scene(args.gaussians, args.width, args.height)
    g = Gaussians.from_numpy(**params, device=device)
    d_color, d_alpha = output_gradients(args.width, args.height, device)
    with wp.ScopedDevice(device):
        # Warm-up compiles/loads every kernel.
        render_backward(render(g, cam), d_color, d_alpha)
        forward_ms = _timed(lambda: render(g, cam), args.repeats)
        both_ms = _timed(lambda: render_backward(render(g, cam), d_color, d_alpha), args.repeats)
        r = render(g, cam)
    record = {
        "render_ms_per_frame": round(forward_ms, 3),
        "forward_backward_ms_per_frame": round(both_ms, 3),
        "gaussians": args.gaussians,
        "width": args.width,
        "height": args.height,
        "device": str(device),
        "card": device.name,
        "tile_intersections": r.num_intersections,
        "mean_alpha": round(float(r.alpha_numpy().mean()), 4),
    }
    print(json.dumps(record))
    if args.write:
        import sys
        from pathlib import Path

        sys.path.insert(0, str(Path(__file__).resolve().parent))
        import benchmeta

        record = dict(benchmeta.machine(str(device)), **record)
        print("wrote", benchmeta.write(f"raster-{str(device).replace(':', '')}", record))


if __name__ == "__main__":
    main()
