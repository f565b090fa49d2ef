"""Our Warp rasterizer against a peer on the same Gaussians and camera, in one process.

    python bench/bench_peer_raster.py --gaussians 100000 --width 1920 --height 1080 [--out DIR]

The peer is `gswarp` (PyPI: a pure-Warp 3DGS rasterizer behind a PyTorch autograd function),
so it needs `torch` and a CUDA device; it is run only on the GPU machine. Both renderers get
the scene of `bench_raster.scene` (the same random splats and pinhole camera), converted to
the peer's 3DGS conventions (activated opacity and scale, view and full projection matrices
transposed, tan of the half field of view); the two images are compared (PSNR, max abs
difference) so a ratio is only quoted for renderers that draw the same picture.
Times: wall clock per frame after warm-up, device synchronised, median of `--repeats` runs.
Writes `peer-raster-<card>.json` under --out when given.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench_raster import output_gradients, scene  # noqa: E402

from solver.gaussians import Gaussians, render, render_backward  # noqa: E402


def _median_ms(fn, sync, repeats: int, inner: int = 5) -> float:
    runs = []
    for _ in range(repeats):
        sync()
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        sync()
        runs.append((time.perf_counter() - t0) / inner * 1e3)
    return statistics.median(runs)


def projection_3dgs(cam, znear: float, zfar: float):
    """World-to-view and full projection matrices, row-vector (transposed) as 3DGS passes them."""
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = cam.R, cam.t
    fx, fy = cam.K[0, 0], cam.K[1, 1]
    tan_x, tan_y = 0.5 * cam.width / fx, 0.5 * cam.height / fy
    top, right = tan_y * znear, tan_x * znear
    p = np.zeros((4, 4))
    p[0, 0], p[1, 1] = znear / right, znear / top
    p[3, 2] = 1.0
    p[2, 2] = zfar / (zfar - znear)
    p[2, 3] = -(zfar * znear) / (zfar - znear)
    view = w2c.T
    return view, view @ p.T, tan_x, tan_y


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gaussians", type=int, default=100_000)
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--height", type=int, default=1080)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    import torch
    import gswarp

    wp.config.quiet = True
    wp.init()
    device = wp.get_device("cuda:0")
    params, cam = scene(args.gaussians, args.width, args.height)
    # the peer puts the principal point at the image centre; ours is in pixel-index coordinates
    # (pixel i's centre at i), where the centre is (W - 1) / 2
    if abs(cam.K[0, 2] - 0.5 * (cam.width - 1)) > 1e-6 or abs(cam.K[1, 2] - 0.5 * (cam.height - 1)) > 1e-6:
        raise SystemExit("the peer assumes a centred principal point")

    # ours
    g = Gaussians.from_numpy(**params, device=device)
    d_color, d_alpha = output_gradients(args.width, args.height, device)
    with wp.ScopedDevice(device):
        render_backward(render(g, cam), d_color, d_alpha)
        ours_fwd = _median_ms(lambda: render(g, cam), wp.synchronize, args.repeats)
        ours_both = _median_ms(lambda: render_backward(render(g, cam), d_color, d_alpha), wp.synchronize, args.repeats)
        ours_img = render(g, cam).color_numpy()

    # peer, same splats
    tdev = torch.device("cuda:0")
    t = lambda a: torch.tensor(np.asarray(a, dtype=np.float32), device=tdev)  # noqa: E731
    q = params["quats"] / np.linalg.norm(params["quats"], axis=1, keepdims=True)
    means = t(params["means"]).requires_grad_(True)
    shs = t(params["sh"]).requires_grad_(True)
    opac = t(1.0 / (1.0 + np.exp(-params["opacity_logits"]))[:, None]).requires_grad_(True)
    scales = t(np.exp(params["log_scales"])).requires_grad_(True)
    rots = t(q).requires_grad_(True)
    view, full, tan_x, tan_y = projection_3dgs(cam, 0.01, 100.0)
    settings = gswarp.GaussianRasterizationSettings(
        image_height=args.height, image_width=args.width, tanfovx=tan_x, tanfovy=tan_y,
        bg=torch.zeros(3, device=tdev), scale_modifier=1.0, viewmatrix=t(view), projmatrix=t(full),
        sh_degree=3, campos=t(cam.center), prefiltered=False, debug=False, auto_tune_verbose=False)
    rasterizer = gswarp.GaussianRasterizer(settings)
    grad_img = torch.tensor(np.transpose(d_color.numpy(), (2, 0, 1)).copy(), device=tdev)

    def peer_forward():
        means2d = torch.zeros_like(means, requires_grad=True)
        return rasterizer(means3D=means, means2D=means2d, opacities=opac, shs=shs, scales=scales, rotations=rots)[0]

    def peer_both():
        img = peer_forward()
        img.backward(grad_img)

    with torch.no_grad():
        peer_forward()
    peer_both()
    with torch.no_grad():
        peer_fwd = _median_ms(peer_forward, torch.cuda.synchronize, args.repeats)
        peer_img = np.transpose(peer_forward().detach().cpu().numpy(), (1, 2, 0))
    peer_fb = _median_ms(peer_both, torch.cuda.synchronize, args.repeats)

    diff = np.abs(np.clip(ours_img, 0, 1) - np.clip(peer_img, 0, 1))
    mse = float(np.mean(diff ** 2))
    record = {
        "benchmark": "peer_raster",
        "peer": f"gswarp {gswarp.__version__}",
        "torch": torch.__version__,
        "card": device.name,
        "warp_version": wp.config.version,
        "gaussians": args.gaussians, "width": args.width, "height": args.height,
        "ours_forward_ms": round(ours_fwd, 3), "ours_forward_backward_ms": round(ours_both, 3),
        "peer_forward_ms": round(peer_fwd, 3), "peer_forward_backward_ms": round(peer_fb, 3),
        "forward_ratio_peer_over_ours": round(peer_fwd / ours_fwd, 3),
        "forward_backward_ratio_peer_over_ours": round(peer_fb / ours_both, 3),
        "image_psnr_db": round(10 * np.log10(1.0 / max(mse, 1e-12)), 2),
        "image_max_abs_diff": round(float(diff.max()), 5),
        "repeats": args.repeats,
    }
    print(json.dumps(record))
    if args.out:
        import benchmeta

        record = dict(benchmeta.machine("cuda:0"), **record)
        out = Path(args.out) / f"peer-raster-{device.name.lower().replace(' ', '-')}.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(record, indent=2))
        print("wrote", out)


if __name__ == "__main__":
    main()
