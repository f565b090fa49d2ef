"""APIC P2G/G2P round trip in free space conserves linear and angular momentum."""

import numpy as np
import warp as wp

from solver.mpm import GarmentMaterial, MPMSolver, build_model, initial_state


def _grid_momenta(solver):
    m = solver.node_mass().astype(np.float64)
    mv = solver.node_momentum().astype(np.float64)
    nx, ny, nz = solver.dims
    ii, jj, kk = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    xi = np.stack([ii, jj, kk], -1).reshape(-1, 3) * solver.dx + solver.origin.numpy()[0]
    return m.sum(), mv.sum(0), np.cross(xi, mv).sum(0)


def test_apic_round_trip_conserves_momenta():
    rng = np.random.default_rng(0)
    n = 200
    x = rng.uniform(-0.1, 0.1, (n, 3))
    # a particle cloud: no triangles, so no stress; every particle carries mass
    model = build_model(x, np.zeros((0, 3), int), GarmentMaterial(), device="cpu")
    mass = rng.uniform(0.5, 2.0, n).astype(np.float32)
    model.vertex_mass.assign(mass)
    v = rng.standard_normal((n, 3))
    state = initial_state(model, x, v)
    out = initial_state(model, x, v)
    solver = MPMSolver(model, dx=0.03)
    solver.fit_grid(state)
    p_particles = (mass[:, None] * v).sum(0)
    l_particles = np.cross(x, mass[:, None] * v).sum(0)

    solver.transfer_p2g(state, dt=0.0)
    m1, p1, l1 = _grid_momenta(solver)
    assert np.isclose(m1, mass.sum(), rtol=1e-5)
    assert np.allclose(p1, p_particles, rtol=1e-5, atol=1e-5)
    assert np.allclose(l1, l_particles, rtol=1e-4, atol=1e-5)  # C = 0: sum_i w (x_i - x_p) = 0

    solver.grid_update(state, None, dt=0.0, gravity=(0.0, 0.0, 0.0))
    solver.transfer_g2p(state, out, None, dt=0.0)
    # G2P + P2G (APIC) must return the same grid momenta although particle velocities changed
    v2 = out.v.numpy()
    assert not np.allclose(v2, v, atol=1e-2)  # the transfer really filtered the velocities
    solver.transfer_p2g(out, dt=0.0)
    m2, p2, l2 = _grid_momenta(solver)
    assert np.allclose(p2, p1, rtol=1e-4, atol=1e-4)
    assert np.allclose(l2, l1, rtol=1e-4, atol=1e-5)


def test_pic_would_lose_angular_momentum():
    """Control: dropping C (PIC) after G2P loses angular momentum on the same data."""
    rng = np.random.default_rng(1)
    n = 200
    x = rng.uniform(-0.1, 0.1, (n, 3))
    model = build_model(x, np.zeros((0, 3), int), GarmentMaterial(), device="cpu")
    model.vertex_mass.fill_(1.0)
    omega = np.array([0.0, 3.0, 0.0])
    v = np.cross(omega, x)
    state = initial_state(model, x, v)
    out = initial_state(model, x, v)
    solver = MPMSolver(model, dx=0.05)
    solver.fit_grid(state)
    solver.transfer_p2g(state, 0.0)
    _, _, l1 = _grid_momenta(solver)
    solver.grid_update(state, None, 0.0, gravity=(0.0, 0.0, 0.0))
    solver.transfer_g2p(state, out, None, 0.0)
    out.affine.zero_()
    solver.transfer_p2g(out, 0.0)
    _, _, l2 = _grid_momenta(solver)
    assert abs(l2[1] - l1[1]) > 1e-3 * abs(l1[1])
