"""Mesh-bound Gaussians: rigid motion of the mesh moves them rigidly; gradients are exact."""

import numpy as np
from reference import quat_to_matrix

from solver.gaussians import (
    BoundGaussians, Camera, GaussianGrads, bind_to_mesh, bind_to_mesh_backward, render,
)
import warp as wp


def _random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _mesh_and_binding(rng, n=9):
    vertices = rng.normal(size=(6, 3))
    faces = np.array([[0, 1, 2], [2, 3, 4], [1, 4, 5]])
    local = dict(
        face_ids=rng.integers(0, 3, n), offsets=rng.normal(size=(n, 3)) * 0.3,
        log_scales=rng.normal(-1.0, 0.5, size=(n, 3)), quats=rng.normal(size=(n, 4)),
        opacity_logits=rng.normal(size=n), sh=rng.normal(size=(n, 4, 3)) * 0.3,
    )
    return vertices, faces, local


def test_rigidly_moved_mesh_moves_gaussians_rigidly():
    rng = np.random.default_rng(0)
    vertices, faces, local = _mesh_and_binding(rng)
    bound = BoundGaussians.from_numpy(**local, device="cpu")
    rot, shift = _random_rotation(rng), np.array([0.3, -1.0, 2.0])
    a = bind_to_mesh(bound, vertices, faces).numpy()
    b = bind_to_mesh(bound, vertices @ rot.T + shift, faces).numpy()
    np.testing.assert_allclose(b["means"], a["means"] @ rot.T + shift, atol=1e-5)
    np.testing.assert_allclose(b["log_scales"], a["log_scales"], atol=1e-5)
    np.testing.assert_allclose(quat_to_matrix(b["quats"].astype(np.float64)),
                               rot @ quat_to_matrix(a["quats"].astype(np.float64)), atol=1e-5)


def test_binding_definition_on_a_known_triangle():
    # Right triangle in the xy-plane with legs 2 (along x) and 1 (along y): e = x, n = z, k = 1.5.
    vertices = np.array([[0.0, 0, 0], [2.0, 0, 0], [0.0, 1.0, 0]])
    local = dict(face_ids=[0], offsets=[[0.1, 0.2, 0.3]], log_scales=[[0.0, np.log(2.0), 0.0]],
                 quats=[[1.0, 0, 0, 0]], opacity_logits=[0.0], sh=np.zeros((1, 1, 3)))
    g = bind_to_mesh(BoundGaussians.from_numpy(**local, device="cpu"), vertices, [[0, 1, 2]]).numpy()
    np.testing.assert_allclose(g["means"][0], np.array([2.0, 1.0, 0.0]) / 3 + 1.5 * np.array([0.1, 0.2, 0.3]), atol=1e-6)
    np.testing.assert_allclose(np.exp(g["log_scales"][0]), [1.5, 3.0, 1.5], rtol=1e-6)
    np.testing.assert_allclose(np.abs(g["quats"][0]), [1.0, 0, 0, 0], atol=1e-6)


def test_rigid_mesh_and_camera_motion_leaves_the_image_unchanged():
    rng = np.random.default_rng(3)
    vertices, faces, local = _mesh_and_binding(rng, 12)
    vertices = vertices * 0.5 + [0.0, 0.0, 4.0]
    # Degree 0 only: SH directions are world-frame, so view-dependent colour is not rigid-invariant.
    local["sh"] = local["sh"][:, :1]
    bound = BoundGaussians.from_numpy(**local, device="cpu")
    cam = Camera.look_at([0, 0, 0], [0, 0, 4], [0, -1, 0], 40.0, 40.0, 32, 24)
    rot, shift = _random_rotation(rng), np.array([1.0, 2.0, -0.5])
    moved_cam = Camera(K=cam.K, R=cam.R @ rot.T, t=cam.t - cam.R @ rot.T @ shift, width=32, height=24)
    a = render(bind_to_mesh(bound, vertices, faces), cam).color_numpy()
    b = render(bind_to_mesh(bound, vertices @ rot.T + shift, faces), moved_cam).color_numpy()
    assert a.max() > 0.1
    np.testing.assert_allclose(a, b, atol=2e-4)


def test_binding_gradients_match_finite_differences():
    rng = np.random.default_rng(1)
    vertices, faces, local = _mesh_and_binding(rng, 7)
    n = 7
    w_means, w_quats, w_scales = rng.normal(size=(n, 3)), rng.normal(size=(n, 4)), rng.normal(size=(n, 3))

    def loss(loc, verts=vertices):
        g = bind_to_mesh(BoundGaussians.from_numpy(**loc, device="cpu"), verts, faces).numpy()
        return float((g["means"] * w_means).sum() + (g["quats"] * w_quats).sum() + (g["log_scales"] * w_scales).sum())

    def f32(a):
        return wp.array(np.asarray(a, dtype=np.float32), dtype=float, device="cpu")

    world = GaussianGrads(means=f32(w_means), quats=f32(w_quats), log_scales=f32(w_scales),
                          opacity_logits=f32(np.ones(n)), sh=f32(np.ones((n, 4, 3))),
                          means2d=wp.zeros(n, dtype=wp.vec2, device="cpu"))
    grads = bind_to_mesh_backward(BoundGaussians.from_numpy(**local, device="cpu"), vertices, faces, world).numpy()
    h = 1e-3
    for name in ("offsets", "log_scales", "quats"):
        fd = np.zeros(local[name].shape)
        for idx in np.ndindex(fd.shape):
            p = {k: v.copy() for k, v in local.items()}
            p[name][idx] += h
            lp = loss(p)
            p[name][idx] -= 2 * h
            fd[idx] = (lp - loss(p)) / (2 * h)
        np.testing.assert_allclose(grads[name], fd, atol=2e-3, rtol=1e-3, err_msg=name)
    fd = np.zeros(vertices.shape)
    for idx in np.ndindex(fd.shape):
        v = vertices.copy()
        v[idx] += h
        lp = loss(local, v)
        v[idx] -= 2 * h
        fd[idx] = (lp - loss(local, v)) / (2 * h)
    np.testing.assert_allclose(grads["vertices"], fd, atol=5e-3, rtol=1e-3)
    np.testing.assert_allclose(grads["opacity_logits"], 1.0)  # passed through unchanged
