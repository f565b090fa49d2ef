"""A sheet in free space falls as y0 - g t^2 / 2 (symplectic Euler: y0 - g dt^2 n(n+1)/2)."""

import numpy as np

from solver.mpm import simulate_garment
from solver_scenes import CLOTH, sheet

G = 9.81


def test_free_fall_matches_analytic():
    v, f = sheet(9, 9, 0.16, 0.16, 1.0)
    fps, substeps, n_frames = 25.0, 50, 6
    r = simulate_garment(v, f, None, np.zeros((0, 3), int), np.zeros((n_frames, 0, 3)), fps, CLOTH, dx=0.02, substeps=substeps)
    assert r.success.all()
    assert (r.substeps == substeps).all()
    dt = 1.0 / (fps * substeps)
    n = np.arange(n_frames) * substeps
    t = n * dt
    y = r.positions[0, :, :, 1].mean(axis=1)
    discrete = 1.0 - G * dt * dt * n * (n + 1) / 2.0
    assert np.allclose(y, discrete, atol=2e-5), y - discrete
    # against the continuous trajectory the error is first order: g t dt / 2
    assert np.all(np.abs(y - (1.0 - 0.5 * G * t * t)) <= 0.5 * G * t * dt + 2e-5)
    vy = r.velocities[0, :, :, 1].mean(axis=1)
    assert np.allclose(vy, -G * t, atol=1e-4)
    # no in-plane deformation develops in uniform free fall
    assert r.max_edge_stretch.max() < 1.0 + 1e-4
