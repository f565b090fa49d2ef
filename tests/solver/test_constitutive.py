"""The QR-based anisotropic stress is the gradient of its energy; the normal term resists compression only."""

import numpy as np
import warp as wp

from solver.mpm import kernels as k

PARAMS = (1000.0, 600.0, 300.0, 800.0)  # mu, lambda, gamma, kappa [Pa]


def _eval(F, iso=0):
    fa = wp.array(F.astype(np.float32), dtype=wp.mat33, device="cpu")
    P = wp.zeros(len(F), dtype=wp.mat33, device="cpu")
    psi = wp.zeros(len(F), dtype=float, device="cpu")
    wp.launch(k.eval_pk1, dim=len(F), inputs=[fa, wp.vec4(*PARAMS), iso, P, psi], device="cpu")
    return P.numpy().astype(np.float64), psi.numpy().astype(np.float64)


def _random_f(n, seed=0):
    rng = np.random.default_rng(seed)
    F = np.eye(3) + 0.3 * rng.standard_normal((n, 3, 3))
    F[:, 2, 2] = np.abs(F[:, 2, 2])
    return F


def test_anisotropic_stress_is_energy_gradient():
    F = _random_f(48)
    P, _ = _eval(F)
    h = 1e-3
    fd = np.zeros_like(F)
    for i in range(3):
        for j in range(3):
            Fp, Fm = F.copy(), F.copy()
            Fp[:, i, j] += h
            Fm[:, i, j] -= h
            fd[:, i, j] = (_eval(Fp)[1] - _eval(Fm)[1]) / (2 * h)
    rel = np.abs(fd - P).max(axis=(1, 2)) / (np.abs(P).max(axis=(1, 2)) + 1.0)
    assert rel.max() < 2e-3, rel.max()


def test_stress_is_frame_indifferent():
    F = _random_f(16, seed=1)
    P, _ = _eval(F)
    rng = np.random.default_rng(2)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    q *= np.sign(np.linalg.det(q))
    Pq, _ = _eval(q @ F)
    assert np.allclose(Pq, q @ P, atol=1e-3 * np.abs(P).max())


def test_normal_term_resists_compression_only():
    # F = diag(1, 1, s): pure normal stretch of the layer.
    for s, expect_stress in ((0.8, True), (1.3, False)):
        F = np.diag([1.0, 1.0, s])[None]
        P, _ = _eval(F)
        p33 = P[0, 2, 2]
        if expect_stress:
            assert np.isclose(p33, -PARAMS[3] * (1 - s) ** 2, rtol=1e-4)  # kappa (1-r33)^2 pushes back
        else:
            assert abs(p33) < 1e-6


def test_isotropic_fixed_corotated_matches_formula():
    F = _random_f(8, seed=3)
    P, _ = _eval(F, iso=1)
    mu, lam = PARAMS[:2]
    for f, p in zip(F, P):
        u, s, vt = np.linalg.svd(f)
        r = u @ vt
        j = np.linalg.det(f)
        expect = 2 * mu * (f - r) + lam * (j - 1) * j * np.linalg.inv(f).T
        assert np.allclose(p, expect, atol=1e-3 * np.abs(expect).max())
