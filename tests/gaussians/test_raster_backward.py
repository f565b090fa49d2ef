"""Backward pass against central finite differences of the forward pass.

The forward pass has true jump discontinuities (a splat's tail crossing the 1/255 alpha cut at
some pixel, early termination); moving a mean by 0.01 crosses several. So the derivative is
estimated robustly: the loss is sampled at x0 + k*delta (k = -3..3) and the median of the six
successive slopes is taken. A jump corrupts one or two slopes; a wrong gradient moves all.
"""

import numpy as np
import pytest
from gaussian_scenes import random_scene

from solver.gaussians import Camera, Gaussians, render, render_backward

H, W = 20, 36
KINDS = ["means", "quats", "log_scales", "opacity_logits", "sh"]


def _loss(params, cam, wc, wa, bg):
    r = render(Gaussians.from_numpy(**params, device="cpu"), cam, background=bg)
    return float((r.color_numpy().astype(np.float64) * wc).sum() + (r.alpha_numpy().astype(np.float64) * wa).sum())


def _robust_derivative(params, name, idx, loss, delta=5e-4, k=3):
    values = []
    for j in range(-k, k + 1):
        p = {key: v.copy() for key, v in params.items()}
        p[name][idx] += j * delta
        values.append(loss(p))
    return float(np.median(np.diff(values) / delta))


@pytest.mark.parametrize("seed,sh_degree", [(5, 3), (6, 1)])
def test_gradients_match_finite_differences(seed, sh_degree):
    rng = np.random.default_rng(seed)
    # 36x20 spans 3x2 tiles; the splats overlap each other and tile borders.
    cam = Camera.look_at([0, 0, 0], [0, 0, 4], [0, -1, 0], 40.0, 40.0, W, H)
    params = random_scene(rng, 4, sh_degree, spread=0.6, log_scale=(-1.8, -1.0))
    wc, wa = rng.normal(size=(H, W, 3)), rng.normal(size=(H, W))
    bg = (0.3, 0.1, 0.6)
    result = render(Gaussians.from_numpy(**params, device="cpu"), cam, background=bg)
    assert result.visible.all()
    grads = render_backward(result, wc, wa).numpy()

    def loss(p):
        return _loss(p, cam, wc, wa, bg)

    for name in KINDS:
        analytic = grads[name]
        assert np.abs(analytic).max() > 1e-2, name  # the parameter does matter
        for idx in np.ndindex(params[name].shape):
            err = abs(_robust_derivative(params, name, idx, loss) - analytic[idx])
            assert err <= 5e-3 + 1e-2 * abs(analytic[idx]), (name, idx, analytic[idx], err)


def test_background_and_alpha_gradients_only():
    # dL/dalpha alone and a background colour still give exact opacity gradients.
    rng = np.random.default_rng(7)
    cam = Camera.look_at([0, 0, 0], [0, 0, 4], [0, -1, 0], 40.0, 40.0, 24, 16)
    params = random_scene(rng, 3, 0, spread=0.4, log_scale=(-1.6, -1.2))
    wa = rng.normal(size=(16, 24))
    bg = (1.0, 1.0, 1.0)
    result = render(Gaussians.from_numpy(**params, device="cpu"), cam, background=bg)
    grads = render_backward(result, np.zeros((16, 24, 3)), wa).numpy()

    def loss(p):
        return _loss(p, cam, np.zeros((16, 24, 3)), wa, bg)

    for idx in np.ndindex(params["opacity_logits"].shape):
        err = abs(_robust_derivative(params, "opacity_logits", idx, loss) - grads["opacity_logits"][idx])
        assert err <= 5e-3 + 1e-2 * abs(grads["opacity_logits"][idx])
    assert np.abs(grads["sh"]).max() == 0.0  # colour does not reach alpha
