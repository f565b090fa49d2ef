"""Body driving: linear blend skinning as a Warp kernel, and per-frame mesh interpolation.

The cloth solver only needs body vertex positions per frame; velocities inside a frame are the
frame difference times fps (positions move linearly between frames).
"""

from __future__ import annotations

import numpy as np
import warp as wp


@wp.kernel
def lbs_kernel(
    rest: wp.array(dtype=wp.vec3),
    skin_indices: wp.array2d(dtype=int),
    skin_weights: wp.array2d(dtype=float),
    joint_matrices: wp.array(dtype=wp.mat44),
    posed: wp.array(dtype=wp.vec3),
):
    """x = sum_k w_k (M_{j_k} [X; 1]); weights are renormalised so a partial row still works."""
    i = wp.tid()
    p = wp.vec4(rest[i][0], rest[i][1], rest[i][2], 1.0)
    acc = wp.vec4(0.0)
    wsum = float(0.0)
    for k in range(skin_indices.shape[1]):
        w = skin_weights[i, k]
        if w != 0.0:
            acc += w * (joint_matrices[skin_indices[i, k]] * p)
            wsum += w
    if wsum > 0.0:
        acc = acc / wsum
        posed[i] = wp.vec3(acc[0], acc[1], acc[2])
    else:
        posed[i] = rest[i]  # unskinned vertex stays at rest rather than collapsing to the origin


def skin_vertices(rest_vertices, skin_indices, skin_weights, joint_matrices, device: str = "cpu") -> np.ndarray:
    """LBS for one pose. joint_matrices (J,4,4): skinning matrices world_pose @ inverse(bind)."""
    rest = np.asarray(rest_vertices, dtype=np.float32).reshape(-1, 3)
    idx = np.asarray(skin_indices, dtype=np.int32).reshape(rest.shape[0], -1)
    w = np.asarray(skin_weights, dtype=np.float32).reshape(rest.shape[0], -1)
    mats = np.asarray(joint_matrices, dtype=np.float32).reshape(-1, 4, 4)
    if idx.shape != w.shape:
        raise ValueError("skin_indices and skin_weights must both be (V, K)")
    if idx.size and (idx.min() < 0 or idx.max() >= mats.shape[0]):
        raise ValueError("skin_indices refer to a joint that does not exist")
    out = wp.zeros(rest.shape[0], dtype=wp.vec3, device=device)
    wp.launch(
        lbs_kernel,
        dim=rest.shape[0],
        inputs=[
            wp.array(rest, dtype=wp.vec3, device=device),
            wp.array(idx, dtype=int, device=device),
            wp.array(w, dtype=float, device=device),
            wp.array(mats, dtype=wp.mat44, device=device),
        ],
        outputs=[out],
        device=device,
    )
    return out.numpy()


def skin_sequence(rest_vertices, skin_indices, skin_weights, joint_matrices_per_frame, device: str = "cpu") -> np.ndarray:
    """(N, V, 3) body positions for (N, J, 4, 4) skinning matrices."""
    return np.stack([skin_vertices(rest_vertices, skin_indices, skin_weights, m, device) for m in joint_matrices_per_frame])


@wp.kernel
def lerp_kernel(a: wp.array(dtype=wp.vec3), b: wp.array(dtype=wp.vec3), s: float, out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    out[i] = a[i] + s * (b[i] - a[i])


def interpolate_frames(frames, t: float, fps: float, device: str = "cpu"):
    """(positions, velocities) of a per-frame mesh sequence at time t [s], linear inside a frame."""
    frames = np.asarray(frames, dtype=np.float32)
    f = t * fps
    n = int(np.clip(np.floor(f), 0, max(frames.shape[0] - 2, 0)))
    if frames.shape[0] == 1:
        return frames[0].copy(), np.zeros_like(frames[0])
    s = float(np.clip(f - n, 0.0, 1.0))
    a = wp.array(frames[n], dtype=wp.vec3, device=device)
    b = wp.array(frames[n + 1], dtype=wp.vec3, device=device)
    out = wp.zeros_like(a)
    wp.launch(lerp_kernel, dim=len(a), inputs=[a, b, s, out], device=device)
    return out.numpy(), (frames[n + 1] - frames[n]) * fps


def frame_velocities(frames, fps: float) -> np.ndarray:
    """(N-1, V, 3) constant in-frame velocities: frame difference times fps."""
    frames = np.asarray(frames, dtype=np.float64)
    return np.diff(frames, axis=0) * fps
