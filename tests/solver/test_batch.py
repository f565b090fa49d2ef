"""A batch of B instances in one launch per kernel equals B separate runs."""

import numpy as np

from solver.mpm import SolverConfig, simulate_garment
from solver_scenes import CLOTH, icosphere, sheet, static_frames


def test_batched_equals_separate():
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(9, 9, 0.2, 0.2, 0.1)
    frames = static_frames(sv, 6)
    mats = [CLOTH, CLOTH.replace(youngs_modulus=2e4, density=300.0), CLOTH.replace(rest_shape_alpha=0.9, body_friction=0.1)]
    cfg = SolverConfig(margin_cells=4)
    sub = 80  # above every instance's CFL bound, so all runs take the same dt
    batched = simulate_garment(v, f, None, sf, frames, 25.0, mats, 0.025, sub, config=cfg)
    assert (batched.substeps == sub).all()
    for i, m in enumerate(mats):
        single = simulate_garment(v, f, None, sf, frames, 25.0, m, 0.025, sub, config=cfg)
        assert (single.substeps == sub).all()
        assert np.allclose(batched.positions[i], single.positions[0], atol=2e-6), i
        assert np.array_equal(batched.ok[i], single.ok[0])
    # the instances really differ (E, rho, alpha, friction each change the motion)
    assert np.abs(batched.positions[0, -1] - batched.positions[1, -1]).max() > 1e-4
    assert np.abs(batched.positions[0, -1] - batched.positions[2, -1]).max() > 1e-4
