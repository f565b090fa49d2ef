"""SSIM / L1 / PSNR and the Adam optimiser."""

import numpy as np
import warp as wp

from solver.gaussians import Adam, l1, photometric_loss, psnr, ssim


def test_ssim_of_identical_images_is_one():
    img = np.random.default_rng(0).uniform(size=(23, 31, 3))
    assert abs(ssim(img, img) - 1.0) < 1e-12
    value, grad = ssim(img, img, return_grad=True)
    assert abs(value - 1.0) < 1e-12 and np.abs(grad).max() < 1e-10  # a maximum
    assert ssim(img, np.clip(img + 0.2 * np.random.default_rng(1).normal(size=img.shape), 0, 1)) < 0.9


def test_ssim_matches_a_direct_windowed_computation():
    # Direct per-pixel evaluation with an explicit 11x11 window and zero padding.
    rng = np.random.default_rng(2)
    x, y = rng.uniform(size=(14, 15)), rng.uniform(size=(14, 15))
    g = np.exp(-((np.arange(11) - 5) ** 2) / (2 * 1.5**2))
    win = np.outer(g, g) / g.sum() ** 2
    xp, yp = np.pad(x, 5), np.pad(y, 5)
    vals = []
    for i in range(14):
        for j in range(15):
            a, b = xp[i:i + 11, j:j + 11], yp[i:i + 11, j:j + 11]
            mx, my = (win * a).sum(), (win * b).sum()
            vx, vy = (win * a * a).sum() - mx**2, (win * b * b).sum() - my**2
            cxy = (win * a * b).sum() - mx * my
            c1, c2 = 0.01**2, 0.03**2
            vals.append((2 * mx * my + c1) * (2 * cxy + c2) / ((mx**2 + my**2 + c1) * (vx + vy + c2)))
    assert abs(ssim(x, y) - np.mean(vals)) < 1e-12


def test_ssim_and_loss_gradients_match_finite_differences():
    rng = np.random.default_rng(3)
    x, y = rng.uniform(size=(13, 17, 3)), rng.uniform(size=(13, 17, 3))
    _, grad = ssim(x, y, return_grad=True)
    _, lgrad = photometric_loss(x, y, return_grad=True)
    h = 1e-6
    for idx in [(0, 0, 0), (6, 8, 1), (12, 16, 2), (3, 14, 0), (10, 2, 2)]:
        xp, xm = x.copy(), x.copy()
        xp[idx] += h
        xm[idx] -= h
        assert abs((ssim(xp, y) - ssim(xm, y)) / (2 * h) - grad[idx]) < 1e-7
        fd = (photometric_loss(xp, y) - photometric_loss(xm, y)) / (2 * h)
        assert abs(fd - lgrad[idx]) < 1e-7
    assert np.abs(grad).max() > 1e-4


def test_l1_and_psnr():
    x = np.zeros((4, 5, 3))
    y = np.full((4, 5, 3), 0.1)
    assert abs(l1(x, y) - 0.1) < 1e-12
    assert abs(psnr(x, y) - 20.0) < 1e-9
    mask = np.zeros((4, 5), dtype=bool)
    mask[0, 0] = True
    y[1:] = 0.0
    assert abs(psnr(x, y, mask) - 20.0) < 1e-9
    assert psnr(x, x) == float("inf")


def test_adam_minimises_a_quadratic():
    target = np.random.default_rng(4).normal(size=(50, 3)).astype(np.float32)
    p = wp.zeros((50, 3), dtype=float, device="cpu")
    opt = Adam({"p": p}, lr=0.05)
    for _ in range(300):
        grad = wp.array(2 * (p.numpy() - target), dtype=float, device="cpu")
        opt.step({"p": grad})
    assert np.abs(p.numpy() - target).max() < 1e-2
