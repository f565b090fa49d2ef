"""Linear blend skinning and transform helpers in numpy (the generator / reference side).

Conventions (shared with body/rig.npz): 4x4 matrices act on column vectors, p' = M @ [p, 1];
world[j] = world[parents[j]] @ local[j]; parents[j] < j; the skinning matrix of joint j is
world[j] @ inverse(bind[j]).
"""
from __future__ import annotations

import numpy as np


def rotation_x(angle: np.ndarray | float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, i = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([i, o, o], -1), np.stack([o, c, -s], -1), np.stack([o, s, c], -1)], -2)


def rotation_y(angle: np.ndarray | float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, i = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, o, s], -1), np.stack([o, i, o], -1), np.stack([-s, o, c], -1)], -2)


def rotation_z(angle: np.ndarray | float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, i = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, o], -1), np.stack([s, c, o], -1), np.stack([o, o, i], -1)], -2)


def euler_yxz(angles: np.ndarray) -> np.ndarray:
    """(..., 3) angles (about x, y, z) -> (..., 3, 3) rotation Ry @ Rx @ Rz.

    Yaw outermost so that a root spin about the up axis composes with any lean or bend.
    """
    angles = np.asarray(angles, np.float64)
    return rotation_y(angles[..., 1]) @ rotation_x(angles[..., 0]) @ rotation_z(angles[..., 2])


def compose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(..., 3, 3) and (..., 3) -> (..., 4, 4)."""
    shape = np.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def world_transforms(local: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """(..., J, 4, 4) local -> world, walking the hierarchy (parents[j] < j)."""
    world = np.empty_like(local)
    for j, parent in enumerate(parents):
        world[..., j, :, :] = local[..., j, :, :] if parent < 0 else world[..., parent, :, :] @ local[..., j, :, :]
    return world


def local_from_world(world: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """Inverse of world_transforms."""
    local = np.empty_like(world)
    for j, parent in enumerate(parents):
        local[..., j, :, :] = world[..., j, :, :] if parent < 0 else \
            np.linalg.inv(world[..., parent, :, :]) @ world[..., j, :, :]
    return local


def skinning_matrices(world: np.ndarray, bind: np.ndarray) -> np.ndarray:
    return world @ np.linalg.inv(bind)


def skin_vertices(rest_vertices: np.ndarray, skin_indices: np.ndarray, skin_weights: np.ndarray,
                  skinning: np.ndarray) -> np.ndarray:
    """LBS. rest (V, 3), indices/weights (V, K), skinning (..., J, 4, 4) -> (..., V, 3)."""
    # Blend the matrices first (V x 12 numbers) instead of skinning each vertex K times.
    blended = np.einsum("vk,...vkij->...vij", skin_weights, skinning[..., skin_indices, :3, :])
    return np.einsum("...vij,vj->...vi", blended[..., :3], rest_vertices) + blended[..., 3]


def pose_vertices(rest_vertices, skin_indices, skin_weights, bind, parents, local_transforms) -> np.ndarray:
    """Body vertices for (N, J, 4, 4) or (J, 4, 4) local joint transforms."""
    world = world_transforms(local_transforms, parents)
    return skin_vertices(rest_vertices, skin_indices, skin_weights, skinning_matrices(world, bind))
