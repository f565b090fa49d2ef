"""Forward pass against the brute-force numpy renderer."""

import numpy as np
import pytest
from gaussian_scenes import random_scene
from reference import render_reference

from solver.gaussians import Camera, Gaussians, render


@pytest.mark.parametrize("sh_degree", [0, 1, 3])
def test_matches_reference_on_random_scenes(sh_degree):
    rng = np.random.default_rng(10 + sh_degree)
    # 37x29 leaves partial tiles on the right and bottom; off-centre principal point.
    cam = Camera.look_at([0.1, -0.2, 0.0], [0.0, 0.0, 4.0], [0, -1, 0], 48.0, 52.0, 37, 29, cx=17.3, cy=15.1)
    params = random_scene(rng, 40, sh_degree, spread=1.2)
    bg = (0.2, 0.5, 0.1)
    result = render(Gaussians.from_numpy(**params, device="cpu"), cam, background=bg)
    ref_color, ref_alpha = render_reference(params, cam, bg)
    assert result.num_intersections > 40  # splats do span several tiles
    assert np.abs(result.color_numpy() - ref_color).max() < 1e-4
    assert np.abs(result.alpha_numpy() - ref_alpha).max() < 1e-4


def test_early_termination_and_opaque_stack_match_reference():
    # Many nearly opaque splats stacked on the optical axis drive T below 1e-4.
    rng = np.random.default_rng(3)
    cam = Camera.look_at([0, 0, 0], [0, 0, 1], [0, -1, 0], 30.0, 30.0, 20, 18)
    params = random_scene(rng, 25, 0, spread=0.3, log_scale=(-1.0, -0.5))
    params["opacity_logits"][:] = 4.0
    result = render(Gaussians.from_numpy(**params, device="cpu"), cam)
    ref_color, ref_alpha = render_reference(params, cam)
    assert ref_alpha.max() > 1 - 2e-4  # T reached its floor: termination happened
    assert np.abs(result.color_numpy() - ref_color).max() < 1e-4
    assert np.abs(result.alpha_numpy() - ref_alpha).max() < 1e-4


def test_depth_is_coverage_weighted_and_empty_is_background():
    cam = Camera.look_at([0, 0, 0], [0, 0, 1], [0, -1, 0], 40.0, 40.0, 32, 32)
    params = dict(
        means=np.array([[0.0, 0.0, 3.0]]), quats=np.array([[1.0, 0, 0, 0]]),
        log_scales=np.full((1, 3), np.log(0.3)), opacity_logits=np.array([10.0]),
        sh=np.zeros((1, 1, 3)),
    )
    result = render(Gaussians.from_numpy(**params, device="cpu"), cam, background=(1.0, 0.0, 0.0))
    depth, alpha, color = result.depth_numpy(), result.alpha_numpy(), result.color_numpy()
    covered = alpha > 0.5
    assert covered.any() and (~covered).any()
    np.testing.assert_allclose(depth[covered], 3.0, rtol=1e-5)
    assert (depth[alpha == 0] == 0).all()
    np.testing.assert_allclose(color[alpha == 0], np.tile([1.0, 0.0, 0.0], ((alpha == 0).sum(), 1)))


def test_active_sh_degree_below_the_stored_one():
    rng = np.random.default_rng(4)
    cam = Camera.look_at([0, 0, 0], [0, 0, 4], [0, -1, 0], 40.0, 40.0, 30, 20)
    params = random_scene(rng, 20, 3)
    result = render(Gaussians.from_numpy(**params, device="cpu"), cam, sh_degree=1)
    ref_color, _ = render_reference(params, cam, sh_degree=1)
    assert np.abs(result.color_numpy() - ref_color).max() < 1e-4
