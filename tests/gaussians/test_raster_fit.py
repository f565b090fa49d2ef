"""A short optimisation through render + render_backward + photometric loss + Adam."""

import numpy as np
from gaussian_scenes import random_scene

from solver.gaussians import Adam, Camera, Gaussians, photometric_loss, psnr, render, render_backward


def test_short_fit_of_a_tiny_target_image():
    rng = np.random.default_rng(0)
    H, W = 32, 32
    cam = Camera.look_at([0, 0, 0], [0, 0, 4], [0, -1, 0], 40.0, 40.0, W, H)
    truth = random_scene(rng, 12, 0, spread=0.8, log_scale=(-1.8, -1.2))
    target = render(Gaussians.from_numpy(**truth, device="cpu"), cam).color_numpy().astype(np.float64)

    # Start from grey, isotropic, half-transparent splats at perturbed positions.
    start = {k: v.copy() for k, v in truth.items()}
    start["means"] += rng.normal(scale=0.08, size=start["means"].shape) * [1, 1, 0]
    start["sh"][:] = 0.0
    start["log_scales"][:] = -1.5
    start["opacity_logits"][:] = 0.0
    g = Gaussians.from_numpy(**start, device="cpu")
    opt = Adam(g.arrays(), lr={"means": 2e-3, "quats": 1e-2, "log_scales": 2e-2, "opacity_logits": 5e-2, "sh": 5e-2})
    losses = []
    for _ in range(60):
        result = render(g, cam)
        loss, d_img = photometric_loss(result.color_numpy(), target, return_grad=True)
        losses.append(loss)
        grads = render_backward(result, d_img)
        opt.step({k: getattr(grads, k) for k in g.arrays()})
    final = render(g, cam).color_numpy()
    assert photometric_loss(final, target) < 0.4 * losses[0]
    assert psnr(final, target) > psnr(render(Gaussians.from_numpy(**start, device="cpu"), cam).color_numpy(), target) + 6


def test_short_fit_through_the_mesh_binding():
    from solver.gaussians import BoundGaussians, bind_to_mesh, bind_to_mesh_backward

    rng = np.random.default_rng(1)
    H, W = 32, 32
    cam = Camera.look_at([0, 0, 0], [0, 0, 4], [0, -1, 0], 40.0, 40.0, W, H)
    # A bumpy 3x3-vertex sheet facing the camera, two Gaussians per face.
    gx, gy = np.meshgrid(np.linspace(-0.8, 0.8, 3), np.linspace(-0.8, 0.8, 3))
    verts = np.stack([gx.ravel(), gy.ravel(), 4.0 + 0.2 * rng.normal(size=9)], -1)
    faces = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [3, 4, 7], [3, 7, 6], [4, 5, 8], [4, 8, 7]])
    n = 16
    truth = dict(face_ids=np.repeat(np.arange(8), 2), offsets=rng.normal(scale=0.2, size=(n, 3)),
                 log_scales=rng.uniform(-1.5, -0.8, (n, 3)), quats=rng.normal(size=(n, 4)),
                 opacity_logits=rng.normal(1.0, 0.5, n), sh=rng.normal(scale=0.8, size=(n, 1, 3)))
    target = render(bind_to_mesh(BoundGaussians.from_numpy(**truth, device="cpu"), verts, faces), cam).color_numpy()

    bound = BoundGaussians.on_faces(8, per_face=2, log_scale=-1.2, device="cpu")
    opt = Adam(bound.trainable(), lr={"offsets": 5e-3, "log_scales": 2e-2, "quats": 1e-2,
                                      "opacity_logits": 5e-2, "sh": 5e-2})
    losses = []
    for _ in range(50):
        result = render(bind_to_mesh(bound, verts, faces), cam)
        loss, d_img = photometric_loss(result.color_numpy(), target, return_grad=True)
        losses.append(loss)
        grads = bind_to_mesh_backward(bound, verts, faces, render_backward(result, d_img))
        opt.step({k: getattr(grads, k) for k in bound.trainable()})
    assert losses[-1] < 0.5 * losses[0]
