"""Known-answer appearance data for tests and the bench: "ground-truth" Gaussians on every face
of a posed mesh (a smooth colour pattern fixed to the surface, darkened by ambient occlusion
as a stand-in for real shadowing) rendered with our rasterizer into masked multi-view images.
"""
from __future__ import annotations

import numpy as np

from .binding import BoundGaussians, bind_to_mesh
from .camera import Camera
from .params import SH_C0
from .render import render
from .shadow import apply_shading, face_features, face_frames


def solver_camera(cam) -> Camera:
    """A capture camera (stages.capture.format.Camera or anything with K/R/t/width/height)."""
    return Camera(K=cam.K, R=cam.R, t=cam.t, width=cam.width, height=cam.height)


def pattern_colors(points) -> np.ndarray:
    p = np.asarray(points, np.float64)
    return np.stack([0.5 + 0.35 * np.sin(7.0 * p[:, 1] + 2.0 * p[:, 0]),
                     0.5 + 0.35 * np.sin(5.0 * p[:, 0] + 3.0 * p[:, 2] + 1.0),
                     0.5 + 0.35 * np.cos(6.0 * p[:, 2] - 4.0 * p[:, 1])], axis=1).clip(0.05, 0.95)


def ground_truth_images(vertices_frames, faces, cameras, shadow_strength: float = 0.6, ao_rays: int = 16,
                        ao_distance: float = 0.3, device="cpu"):
    """(images (C,T,H,W,3) uint8, masks (C,T,H,W) bool) of one Gaussian per face, colour from
    :func:`pattern_colors` at the first frame's centroids, times ``1 − strength·(1 − AO)``."""
    faces = np.asarray(faces, np.int64)
    centroids0, _ = face_frames(vertices_frames[0], faces)
    rgb = pattern_colors(centroids0)
    n = len(faces)
    sh = ((rgb - 0.5) / SH_C0)[:, None, :]
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    log_scales = np.tile([np.log(0.6), np.log(0.6), np.log(0.1)], (n, 1))
    bound = BoundGaussians.from_numpy(np.arange(n), np.zeros((n, 3)), log_scales, quats, np.full(n, 4.0), sh, device=device)
    cams = [solver_camera(c) for c in cameras]
    T = len(vertices_frames)
    images = np.zeros((len(cams), T) + (cams[0].height, cams[0].width, 3), np.uint8)
    masks = np.zeros((len(cams), T) + (cams[0].height, cams[0].width), bool)
    import warp as wp

    for ti, v in enumerate(vertices_frames):
        g = bind_to_mesh(bound, v, faces)
        ao = face_features(v, faces, None, ao_rays, ao_distance, device)[:, 0]
        s = 1.0 - shadow_strength * (1.0 - ao)
        g.sh = wp.array(apply_shading(sh, s).astype(np.float32), dtype=float, device=device)
        for ci, cam in enumerate(cams):
            r = render(g, cam, background=(0.0, 0.0, 0.0))
            images[ci, ti] = np.round(r.color_numpy().clip(0, 1) * 255).astype(np.uint8)
            masks[ci, ti] = r.alpha_numpy() > 0.5
    return images, masks
