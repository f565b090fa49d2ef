"""A strip pinned along its top edge hangs at the elongation derived by hand, and comes to rest.

Hand derivation (nu = 0, so a strip in uniaxial tension has membrane modulus E exactly):
areal mass sigma = rho h (vertices and element particles together), stress volume per area
h/4 (the element particle's quarter). At distance s above the free end the tension per unit
width is sigma g s, the strain eps(s) = sigma g s / (E h / 4) = 4 rho g s / E, and a segment of
rest length l measured up from the free end lengthens by 2 rho g l^2 / E.
"""

import numpy as np
import pytest

from solver.mpm import GarmentMaterial, SolverConfig, simulate_garment
from solver_scenes import pin_to_triangle, static_frames, vertical_strip

E, RHO, H, G = 2.4e4, 200.0, 1.0e-3, 9.81
L, W = 0.4, 0.08
TRI = np.array([[-0.5, 0.99, 0.0], [0.5, 0.99, 0.0], [0.0, 1.5, 0.0]])  # static body triangle, strip's plane


def hang(dx, n_frames=41, substeps=10, damping=10.0):
    ny, nx = int(round(L / dx)) + 1, int(round(W / dx)) + 1
    v, f = vertical_strip(nx, ny, W, L, 1.0)
    att = pin_to_triangle(v, np.arange(nx), TRI)
    mat = GarmentMaterial(youngs_modulus=E, poissons_ratio=0.0, density=RHO, thickness=H)
    # the body is a single open triangle in the strip's plane: the winding-number depth probe
    # has no inside to measure, so it is switched off here
    r = simulate_garment(v, f, att, np.array([[0, 1, 2]]), static_frames(TRI, n_frames), 25.0, mat, dx, substeps,
                         config=SolverConfig(damping=damping, margin_cells=4), check_depth=False)
    rows_y = r.positions[0].reshape(n_frames, ny, nx, 3)[..., 1].mean(-1)
    return r, rows_y, ny, nx


def elongation(l):
    return 2.0 * RHO * G * l * l / E


def test_hanging_strip_rest_and_stretch():
    dx = 0.02
    r, rows_y, ny, nx = hang(dx)
    assert r.success.all()
    # below the attachment stencil (rows >= 2: the pinned row's nodes reach 1.5 dx down)
    l2 = L - 2 * dx
    got = rows_y[-1, 2] - rows_y[-1, -1] - l2
    assert abs(got - elongation(l2)) < 0.03 * elongation(l2), (got, elongation(l2))
    # at rest: kinetic energy far below the elastic/gravity energy scale M g dL
    mass = RHO * H * L * W
    ke = 0.5 * mass * (r.velocities[0] ** 2).sum(-1).mean(-1)
    scale = mass * G * elongation(L)
    assert ke.max() > 1e-2 * scale  # it really moved
    assert ke[-1] < 1e-5 * scale, (ke[-1], scale)
    # the free strip never over-stretches: max edge ratio near the top strain 1 + 4 rho g L / E
    assert r.max_edge_stretch[0, -1] < 1.0 + 1.5 * 4 * RHO * G * L / E


@pytest.mark.slow
def test_refinement_in_dx_converges_first_order():
    """Total elongation (incl. the attachment zone, whose height is ~dx) vs hand value, dx halved twice."""
    errs = []
    for dx in (0.04, 0.02, 0.01):
        _, rows_y, _, _ = hang(dx)
        errs.append(abs(rows_y[-1, 0] - rows_y[-1, -1] - L - elongation(L)))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert errs[0] > errs[1] > errs[2]
    assert orders.min() > 0.7, (errs, orders)
    assert errs[-1] < 0.05 * elongation(L)


def test_joint_space_time_refinement_converges():
    """Dynamics: strip length at t = 0.12 s after release, dx and dt halved together (fixed CFL).

    At fixed dx, MPM does not converge in dt alone: every transfer (and the attachment override of
    the pinned row's stencil) acts once per step, so more steps mean more transfer dissipation.
    """
    lengths = []
    for dx in (0.04, 0.02, 0.01):
        _, rows_y, _, _ = hang(dx, n_frames=4, substeps=int(round(30 * 0.04 / dx)), damping=0.0)
        lengths.append(rows_y[-1, 0] - rows_y[-1, -1])
    e1, e2 = abs(lengths[0] - lengths[1]), abs(lengths[1] - lengths[2])
    order = np.log2(e1 / e2)
    assert lengths[0] > L  # it is stretching under its weight
    assert 0.7 < order < 3.0, (lengths, order)
