"""A cheap fitting scene: a sheet hanging from a bar that sways sideways.

Its stretch under gravity depends on E/rho and the rest length (alpha); its sway on E/rho.
"""
from __future__ import annotations

import numpy as np


def sway_scene(n: int = 8, size: float = 0.4, frames: int = 10, fps: float = 25.0, amplitude: float = 0.08):
    xs = np.linspace(0.0, size, n)
    ys = np.linspace(1.0, 1.0 - size, n)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    rest = np.column_stack([grid, np.zeros(len(grid))])
    faces = []
    for r in range(n - 1):
        for c in range(n - 1):
            a, b, d, e = r * n + c, r * n + c + 1, (r + 1) * n + c, (r + 1) * n + c + 1
            faces += [(a, d, b), (b, d, e)]
    faces = np.array(faces, np.int64)
    # The bar: one long quad just above and along the top row, in the sheet's plane.
    bar = np.array([[-0.05, 1.02, 0.0], [size + 0.05, 1.02, 0.0], [size + 0.05, 0.98, 0.0],
                    [-0.05, 0.98, 0.0]])
    bar_faces = np.array([[0, 3, 1], [1, 3, 2]], np.int64)
    top = np.arange(n)
    tri, bary = [], []
    for v in top:
        p = rest[v]
        for t, (i, j, k) in enumerate(bar_faces):
            a, b, c = bar[i], bar[j], bar[k]
            m = np.column_stack([b - a, c - a])[:2]
            uv = np.linalg.solve(m, (p - a)[:2])
            w = np.array([1 - uv.sum(), uv[0], uv[1]])
            if np.all(w >= -1e-9):
                tri.append(t)
                bary.append(w)
                break
    t = np.arange(frames) / fps
    shift = amplitude * np.sin(2 * np.pi * 1.5 * t)
    body = np.repeat(bar[None], frames, axis=0)
    body[:, :, 0] += shift[:, None]
    attachment = (top, np.array(tri), np.array(bary))
    return rest, faces, attachment, bar_faces, body, fps
