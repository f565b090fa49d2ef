"""CD x 1e3 and F-score against cases with known answers."""

import numpy as np

from solver.metrics import chamfer_fscore, max_edge_stretch, sample_surface
from solver_scenes import icosphere, sheet


def test_concentric_spheres():
    v1, f1 = icosphere(4, 0.30)
    for r2, expect_f in ((0.32, 100.0), (0.35, 0.0)):
        v2, f2 = icosphere(4, r2)
        m = chamfer_fscore(v1, f1, v2, f2, n_samples=20000, seed=0)
        # every point's nearest neighbour on the other sphere is ~(r2 - r1) away
        expect_cd = 1000 * 2 * (r2 - 0.30) ** 2
        assert abs(m["cd_x1e3"] - expect_cd) < 0.08 * expect_cd, (m, expect_cd)
        assert abs(m["fscore"] - expect_f) < 1.0


def test_plane_offset():
    v, f = sheet(11, 11, 1.0, 1.0, 0.0)
    for h in (0.01, 0.05):
        w = v.copy()
        w[:, 1] += h
        m = chamfer_fscore(v, f, w, f, n_samples=20000, seed=1)
        # sampling noise adds the mean squared in-plane nearest distance: ~ 1/(pi n) per side
        assert abs(m["cd_x1e3"] - 2000 * h * h) < 0.02 * 2000 * h * h + 1000 * 2 / (np.pi * 20000) * 1.5
        assert m["fscore"] == (100.0 if h * h <= 1e-3 else 0.0)


def test_identical_meshes_and_seed():
    v, f = icosphere(2, 0.5)
    a = chamfer_fscore(v, f, v, f, n_samples=5000, seed=3)
    b = chamfer_fscore(v, f, v, f, n_samples=5000, seed=3)
    assert a == b
    # only sampling noise remains: for n Poisson points on area A, E[d^2] = A / (pi n) per side
    area = 4 * np.pi * 0.25
    assert abs(a["cd_x1e3"] - 1000 * 2 * area / (np.pi * 5000)) < 0.05
    assert a["fscore"] > 99.0  # a few Poisson gaps exceed 3.16 cm at this sample count


def test_samples_are_area_uniform():
    # two triangles, one 9x the area of the other
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 0, 0], [8, 0, 0], [5, 3, 0]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    p = sample_surface(v, f, 50000, seed=0)
    frac_big = np.mean(p[:, 0] >= 5 - 1e-9)
    assert abs(frac_big - 0.9) < 0.01


def test_edge_stretch_helper():
    v, f = sheet(3, 3, 1.0, 1.0, 0.0)
    w = v * np.array([2.0, 1.0, 1.0])
    assert np.isclose(max_edge_stretch(v, w, f), 2.0)
