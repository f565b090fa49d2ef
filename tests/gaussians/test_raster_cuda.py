"""The same code path on CUDA (skipped where no GPU): images and gradients equal the CPU's."""

import numpy as np
import pytest
import warp as wp
from gaussian_scenes import random_scene

from solver.gaussians import (
    BoundGaussians, Camera, Gaussians, bind_to_mesh, render, render_backward,
)

pytestmark = pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device")


def test_cuda_matches_cpu_forward_and_backward():
    rng = np.random.default_rng(0)
    cam = Camera.look_at([0, 0, 0], [0, 0, 4], [0, -1, 0], 60.0, 60.0, 70, 45)
    params = random_scene(rng, 300, 3, spread=1.2)
    wc, wa = rng.normal(size=(45, 70, 3)), rng.normal(size=(45, 70))
    out = {}
    for device in ("cpu", "cuda:0"):
        r = render(Gaussians.from_numpy(**params, device=device), cam, background=(0.2, 0.3, 0.4))
        out[device] = (r.color_numpy(), r.alpha_numpy(), render_backward(r, wc, wa).numpy())
    (c0, a0, g0), (c1, a1, g1) = out["cpu"], out["cuda:0"]
    np.testing.assert_allclose(c1, c0, atol=1e-5)
    np.testing.assert_allclose(a1, a0, atol=1e-5)
    for name in g0:
        scale = np.abs(g0[name]).max() + 1e-6
        np.testing.assert_allclose(g1[name] / scale, g0[name] / scale, atol=1e-4, err_msg=name)


def test_cuda_binding_matches_cpu():
    rng = np.random.default_rng(1)
    vertices = rng.normal(size=(6, 3))
    faces = np.array([[0, 1, 2], [2, 3, 4], [1, 4, 5]])
    n = 20
    local = dict(face_ids=rng.integers(0, 3, n), offsets=rng.normal(size=(n, 3)) * 0.3,
                 log_scales=rng.normal(size=(n, 3)), quats=rng.normal(size=(n, 4)),
                 opacity_logits=rng.normal(size=n), sh=rng.normal(size=(n, 1, 3)))
    res = {}
    for device in ("cpu", "cuda:0"):
        bound = BoundGaussians.from_numpy(**local, device=device)
        world = bind_to_mesh(bound, vertices, faces)
        res[device] = world.numpy()
    for name in ("means", "quats", "log_scales"):
        np.testing.assert_allclose(res["cuda:0"][name], res["cpu"][name], atol=1e-5)
