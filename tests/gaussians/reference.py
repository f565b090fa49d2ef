"""Brute-force numpy reference renderer (float64): every pixel sorts every Gaussian by depth and
composites them; no tiles, no radius culling. Same conventions as solver.gaussians."""

from __future__ import annotations

import numpy as np

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = [1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396]
SH_C3 = [-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
         -0.4570457994644658, 1.445305721320277, -0.5900435899266435]


def quat_to_matrix(q):
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def sh_basis(d, degree):
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    basis = [np.full_like(x, SH_C0)]
    if degree > 0:
        basis += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree > 1:
        xx, yy, zz = x * x, y * y, z * z
        basis += [SH_C2[0] * x * y, SH_C2[1] * y * z, SH_C2[2] * (2 * zz - xx - yy), SH_C2[3] * x * z,
                  SH_C2[4] * (xx - yy)]
    if degree > 2:
        basis += [SH_C3[0] * y * (3 * xx - yy), SH_C3[1] * x * y * z, SH_C3[2] * y * (4 * zz - xx - yy),
                  SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy), SH_C3[4] * x * (4 * zz - xx - yy),
                  SH_C3[5] * z * (xx - yy), SH_C3[6] * x * (xx - 3 * yy)]
    return np.stack(basis, -1)  # (N, K)


def render_reference(params, camera, background=(0, 0, 0), sh_degree=None, dilation=0.3, margin=0.3):
    means = params["means"].astype(np.float64)
    n = len(means)
    sh = params["sh"].astype(np.float64)
    degree = int(round(np.sqrt(sh.shape[1]))) - 1 if sh_degree is None else sh_degree
    K, R, t = camera.K, camera.R, camera.t
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    W, H = camera.width, camera.height
    p = means @ R.T + t
    z = np.maximum(p[:, 2], camera.near)
    mean2d = np.stack([fx * p[:, 0] / z + cx, fy * p[:, 1] / z + cy], -1)
    u = np.clip(p[:, 0] / z, -(cx + margin * W) / fx, (W - cx + margin * W) / fx)
    v = np.clip(p[:, 1] / z, -(cy + margin * H) / fy, (H - cy + margin * H) / fy)
    J = np.zeros((n, 2, 3))
    J[:, 0, 0] = fx / z
    J[:, 0, 2] = -fx * u / z
    J[:, 1, 1] = fy / z
    J[:, 1, 2] = -fy * v / z
    M = quat_to_matrix(params["quats"].astype(np.float64)) * np.exp(params["log_scales"].astype(np.float64))[:, None, :]
    T = J @ R @ M
    cov = T @ np.transpose(T, (0, 2, 1)) + dilation * np.eye(2)
    conic = np.linalg.inv(cov)
    opacity = 1 / (1 + np.exp(-params["opacity_logits"].astype(np.float64)))
    d = means - camera.center
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rgb = np.einsum("nk,nkc->nc", sh_basis(d, degree), sh[:, : (degree + 1) ** 2])
    color = np.maximum(rgb + 0.5, 0.0)

    valid = p[:, 2] > camera.near
    order = np.argsort(np.where(valid, p[:, 2], np.inf), kind="stable")
    order = order[valid[order]]
    out = np.zeros((H, W, 3))
    alpha_out = np.zeros((H, W))
    bg = np.asarray(background, dtype=np.float64)
    for py in range(H):
        for px in range(W):
            Tr = 1.0
            c = np.zeros(3)
            for g in order:
                dd = np.array([px, py]) - mean2d[g]
                power = 0.5 * dd @ conic[g] @ dd
                if power < 0:
                    continue
                a = min(0.99, opacity[g] * np.exp(-power))
                if a < 1 / 255:
                    continue
                if Tr * (1 - a) < 1e-4:
                    break
                c += a * Tr * color[g]
                Tr *= 1 - a
            out[py, px] = c + Tr * bg
            alpha_out[py, px] = 1 - Tr
    return out, alpha_out
