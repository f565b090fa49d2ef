"""Quasi-shadowing: an occlusion feature of the posed mesh and a small MLP that maps it to a
per-Gaussian shading scalar in (0, 2) which multiplies the Gaussian's colour.

* :func:`ambient_occlusion` casts a fixed (deterministic) cosine-weighted hemisphere of rays
  from points with ``wp.Mesh`` + ``wp.mesh_query_ray_anyhit`` (the yes/no form of
  ``wp.mesh_query_ray``) and returns the unoccluded fraction in
  [0, 1] (1 = open sky, 0 = fully enclosed). No external baker.
* :func:`face_features` gives the per-face network input of a posed mesh: AO on the side the
  normal points to, AO on the other side (cloth is two-sided and its winding is arbitrary) and
  the normal's Y (up) component, evaluated at the face centroids.
* :class:`ShadowMLP`: features -> tanh hidden layer -> 2·sigmoid, numpy float64 with a
  hand-written backward. The output layer starts at zero, so shading starts at exactly 1.
* :func:`apply_shading` / :func:`apply_shading_backward`: multiplying the colour
  ``SH(d) + 0.5`` by ``s`` is the same as ``dc' = s·dc + (s − 1)·0.5/C0`` and
  ``rest' = s·rest`` on the SH coefficients (and the clamp at 0 commutes with s > 0), so the
  unchanged rasterizer renders shaded Gaussians exactly.
"""
from __future__ import annotations

import numpy as np
import warp as wp

from .params import SH_C0

# Only forward kernels here (the MLP backward is numpy): skip generating Warp adjoints.
wp.set_module_options({"enable_backward": False})

NUM_FEATURES = 3


def hemisphere_directions(count: int) -> np.ndarray:
    """(count, 3) cosine-weighted directions about +z on a Fibonacci spiral (deterministic)."""
    i = np.arange(count) + 0.5
    r = np.sqrt(i / count)                      # cosine weighting: uniform disc, lifted
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    d = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1.0 - r * r))], -1)
    return d.astype(np.float32)


@wp.kernel
def _ao_kernel(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), normals: wp.array(dtype=wp.vec3),
               dirs: wp.array(dtype=wp.vec3), max_dist: float, offset: float, out: wp.array(dtype=float)):
    i = wp.tid()
    n = wp.normalize(normals[i])
    # Any tangent frame: the direction set is rotationally spread, so the choice does not matter.
    a = wp.vec3(1.0, 0.0, 0.0)
    if wp.abs(n[0]) > 0.9:
        a = wp.vec3(0.0, 1.0, 0.0)
    t = wp.normalize(wp.cross(a, n))
    b = wp.cross(n, t)
    origin = points[i] + n * offset
    free = float(0.0)
    count = dirs.shape[0]
    for k in range(count):
        d = dirs[k]
        ray = wp.normalize(t * d[0] + b * d[1] + n * d[2])
        # Any hit within max_dist occludes: the any-hit variant of mesh_query_ray stops at the
        # first intersection found instead of searching for the closest one.
        if not wp.mesh_query_ray_anyhit(mesh, origin, ray, max_dist):
            free += 1.0
    out[i] = free / float(count)


def ambient_occlusion(vertices, faces, points, normals, rays: int = 32, max_distance: float = 0.3,
                      offset: float = 1e-4, device="cpu", mesh: "wp.Mesh | None" = None) -> np.ndarray:
    """Unoccluded fraction (N,) in [0, 1] of the hemisphere about ``normals`` at ``points``
    against the triangle mesh (``vertices`` (V,3), ``faces`` (F,3)); occluders farther than
    ``max_distance`` do not count (the usual AO cut-off)."""
    points = np.ascontiguousarray(np.asarray(points, np.float32).reshape(-1, 3))
    if len(points) == 0:
        return np.zeros(0)
    if mesh is None:
        mesh = wp.Mesh(points=wp.array(np.asarray(vertices, np.float32).reshape(-1, 3), dtype=wp.vec3, device=device),
                       indices=wp.array(np.asarray(faces, np.int32).reshape(-1), dtype=wp.int32, device=device))
    out = wp.zeros(len(points), dtype=float, device=device)
    wp.launch(_ao_kernel, len(points), device=device, inputs=[
        mesh.id, wp.array(points, dtype=wp.vec3, device=device),
        wp.array(np.ascontiguousarray(np.asarray(normals, np.float32).reshape(-1, 3)), dtype=wp.vec3, device=device),
        wp.array(hemisphere_directions(rays), dtype=wp.vec3, device=device), float(max_distance), float(offset)],
        outputs=[out])
    return out.numpy().astype(np.float64)


def face_frames(vertices, faces):
    """Centroids (F,3) and unit normals (F,3) of a triangle mesh."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
    return (a + b + c) / 3.0, n


def face_features(vertices, faces, face_subset=None, rays: int = 32, max_distance: float = 0.3,
                  device="cpu") -> np.ndarray:
    """(F', 3) network input per face (all faces, or ``face_subset``): AO along +n, AO along −n,
    n_y — occluders are the whole mesh (body + garment)."""
    centroids, normals = face_frames(vertices, faces)
    if face_subset is not None:
        centroids, normals = centroids[face_subset], normals[face_subset]
    mesh = wp.Mesh(points=wp.array(np.asarray(vertices, np.float32).reshape(-1, 3), dtype=wp.vec3, device=device),
                   indices=wp.array(np.asarray(faces, np.int32).reshape(-1), dtype=wp.int32, device=device))
    ao_pos = ambient_occlusion(None, None, centroids, normals, rays, max_distance, device=device, mesh=mesh)
    ao_neg = ambient_occlusion(None, None, centroids, -normals, rays, max_distance, device=device, mesh=mesh)
    return np.stack([ao_pos, ao_neg, normals[:, 1]], axis=1)


class ShadowMLP:
    """features (N, F) -> shading (N,) = 2·sigmoid(W2 tanh(W1 (2x − 1) + b1) + b2), in (0, 2)."""

    def __init__(self, num_features: int = NUM_FEATURES, hidden: int = 16, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.params = {
            "W1": rng.normal(0.0, 1.0 / np.sqrt(num_features), (num_features, hidden)),
            "b1": np.zeros(hidden),
            "W2": np.zeros((hidden, 1)),   # shading starts at exactly 1
            "b2": np.zeros(1),
        }
        self._cache = None

    def state(self) -> dict:
        return {f"shadow_{k}": v.copy() for k, v in self.params.items()}

    @staticmethod
    def from_state(state: dict) -> "ShadowMLP":
        W1 = np.asarray(state["shadow_W1"], np.float64)
        m = ShadowMLP(W1.shape[0], W1.shape[1])
        m.params = {k: np.asarray(state[f"shadow_{k}"], np.float64).copy() for k in ("W1", "b1", "W2", "b2")}
        return m

    def forward(self, x) -> np.ndarray:
        x = 2.0 * np.asarray(x, np.float64) - 1.0
        p = self.params
        h = np.tanh(x @ p["W1"] + p["b1"])
        z = (h @ p["W2"] + p["b2"])[:, 0]
        sig = 1.0 / (1.0 + np.exp(-z))
        self._cache = (x, h, sig)
        return 2.0 * sig

    def backward(self, d_shading) -> dict:
        """Gradients of the parameters given dL/d(shading) (N,), for the last :meth:`forward`."""
        x, h, sig = self._cache
        p = self.params
        dz = np.asarray(d_shading, np.float64) * 2.0 * sig * (1.0 - sig)
        d_h = dz[:, None] * p["W2"][:, 0][None, :]
        d_pre = d_h * (1.0 - h * h)
        return {"W1": x.T @ d_pre, "b1": d_pre.sum(0), "W2": (h.T @ dz)[:, None], "b2": np.array([dz.sum()])}


class NumpyAdam:
    """Adam for a dict of numpy arrays (updated in place)."""

    def __init__(self, params: dict, lr: float, betas=(0.9, 0.999), eps=1e-8):
        self.params, self.lr, self.betas, self.eps, self.t = params, lr, betas, eps, 0
        self.m = {k: np.zeros_like(v) for k, v in params.items()}
        self.v = {k: np.zeros_like(v) for k, v in params.items()}

    def step(self, grads: dict) -> None:
        self.t += 1
        b1, b2 = self.betas
        for k, g in grads.items():
            if k not in self.params:
                continue
            self.m[k] = b1 * self.m[k] + (1 - b1) * g
            self.v[k] = b2 * self.v[k] + (1 - b2) * g * g
            mh = self.m[k] / (1 - b1**self.t)
            vh = self.v[k] / (1 - b2**self.t)
            self.params[k] -= self.lr * mh / (np.sqrt(vh) + self.eps)


def apply_shading(sh: np.ndarray, shading: np.ndarray) -> np.ndarray:
    """SH coefficients (N,K,3) whose colour is ``shading`` (N,) times that of ``sh``."""
    s = np.asarray(shading, np.float64)[:, None, None]
    out = np.asarray(sh, np.float64) * s
    out[:, 0, :] += (s[:, 0, :] - 1.0) * (0.5 / SH_C0)
    return out


def apply_shading_backward(sh: np.ndarray, shading: np.ndarray, d_out: np.ndarray):
    """(dL/d sh, dL/d shading) from dL/d(shaded sh)."""
    d_out = np.asarray(d_out, np.float64)
    s = np.asarray(shading, np.float64)[:, None, None]
    d_sh = d_out * s
    d_s = (d_out * np.asarray(sh, np.float64)).sum(axis=(1, 2)) + d_out[:, 0, :].sum(axis=1) * (0.5 / SH_C0)
    return d_sh, d_s
