"""Degenerate Gaussians must neither crash nor produce NaN, forward or backward."""

import numpy as np
from gaussian_scenes import random_scene

from solver.gaussians import Camera, Gaussians, render, render_backward


def _degenerate_scene():
    rng = np.random.default_rng(0)
    p = random_scene(rng, 12, 3)
    p["log_scales"][0] = -30.0  # zero scale (exp underflows to ~0)
    p["log_scales"][1] = -np.inf  # exactly zero scale
    p["means"][2] = [0.1, 0.0, -2.0]  # behind the camera
    p["means"][3] = [0.0, 0.0, 0.0]  # at the camera centre
    p["means"][4] = [50.0, -40.0, 3.0]  # far off-screen
    p["log_scales"][5] = 12.0  # huge: covers everything
    p["log_scales"][6] = [40.0, -40.0, 0.0]  # overflowing covariance along one axis
    p["quats"][7] = 0.0  # zero quaternion
    p["opacity_logits"][8] = -40.0  # invisible
    p["means"][9] = [0.3, 0.2, 0.005]  # inside the near plane
    p["means"][10] = [1e6, 1e6, 1e6]  # far away, at the edge of float32 comfort
    return p


def test_degenerate_gaussians_are_finite_forward_and_backward():
    cam = Camera.look_at([0, 0, 0], [0, 0, 4], [0, -1, 0], 40.0, 40.0, 40, 24)
    p = _degenerate_scene()
    result = render(Gaussians.from_numpy(**p, device="cpu"), cam, background=(0.5, 0.5, 0.5))
    for img in (result.color_numpy(), result.alpha_numpy(), result.depth_numpy()):
        assert np.isfinite(img).all()
    assert 0.0 <= result.alpha_numpy().min() and result.alpha_numpy().max() <= 1.0
    vis = result.visible
    assert not vis[[2, 3, 4, 8, 9]].any()  # culled
    assert vis[5]  # the huge one is drawn
    rng = np.random.default_rng(1)
    grads = render_backward(result, rng.normal(size=(24, 40, 3)), rng.normal(size=(24, 40))).numpy()
    for name, g in grads.items():
        assert np.isfinite(g).all(), name
    assert (grads["means"][[2, 3, 4, 8, 9]] == 0).all()


def test_empty_scene_and_all_culled():
    cam = Camera.look_at([0, 0, 0], [0, 0, 4], [0, -1, 0], 40.0, 40.0, 20, 10)
    empty = Gaussians.zeros(0, device="cpu")
    result = render(empty, cam, background=(0.1, 0.2, 0.3))
    np.testing.assert_allclose(result.color_numpy(), np.broadcast_to([0.1, 0.2, 0.3], (10, 20, 3)), rtol=1e-6)
    assert render_backward(result, np.ones((10, 20, 3))).means.shape == (0, 3)
    behind = random_scene(np.random.default_rng(2), 5, 0, depth=-4.0)
    result = render(Gaussians.from_numpy(**behind, device="cpu"), cam)
    assert result.num_intersections == 0 and result.alpha_numpy().max() == 0.0
    grads = render_backward(result, np.ones((10, 20, 3))).numpy()
    assert all(np.isfinite(g).all() and (g == 0).all() for g in grads.values())
