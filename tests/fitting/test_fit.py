"""Physics fitting: the optimiser, identifiability, and recovery of known parameters."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sway_scene import sway_scene  # noqa: E402

from solver.fit import fit_garment_physics, levenberg_marquardt  # noqa: E402


def test_lm_recovers_an_exponential_decay_in_few_batches():
    t = np.linspace(0.0, 2.0, 40)
    truth = np.array([1.7, 0.8])
    data = truth[0] * np.exp(-truth[1] * t)
    calls = []

    def evaluate(thetas):
        calls.append(len(thetas))
        return np.stack([th[0] * np.exp(-th[1] * t) - data for th in thetas])

    fit = levenberg_marquardt(evaluate, [1.0, 0.3], steps=[1e-6, 1e-6], max_iterations=30)
    assert np.allclose(fit.theta, truth, rtol=1e-5)
    assert fit.iterations <= 15 and fit.batches == len(calls) and fit.evaluations == sum(calls)
    assert fit.cost < 1e-12


def test_lm_marks_failed_runs_and_stays_in_bounds():
    def evaluate(thetas):
        rows = np.stack([np.array([th[0] - 5.0]) for th in thetas])
        rows[thetas[:, 0] > 3.0] = np.nan          # "simulation failed" beyond 3
        return rows

    fit = levenberg_marquardt(evaluate, [0.0], steps=[1e-3], lower=[-1.0], upper=[2.5])
    assert -1.0 <= fit.theta[0] <= 2.5
    assert fit.theta[0] == pytest.approx(2.5, abs=1e-6)


def test_motion_depends_only_on_stiffness_to_density_ratios():
    """Scaling E, gamma, kappa and rho by one factor leaves the simulated motion unchanged."""
    from solver.mpm import GarmentMaterial, simulate_garment

    rest, faces, att, bar_faces, body, fps = sway_scene(n=6, frames=5)
    base = GarmentMaterial(youngs_modulus=4e5)
    k = 4.0
    scaled = base.replace(youngs_modulus=base.youngs_modulus * k, density=base.density * k,
                          shear_stiffness=base.shear_stiffness * k, normal_stiffness=base.normal_stiffness * k)
    other = base.replace(youngs_modulus=base.youngs_modulus * k)
    r = simulate_garment(rest, faces, att, bar_faces, body, fps, [base, scaled, other], dx=0.05, substeps=40,
                         check_depth=False)
    assert r.ok.all()
    same = np.abs(r.positions[1] - r.positions[0]).max()
    different = np.abs(r.positions[2] - r.positions[0]).max()
    assert same < 1e-5, same
    assert different > 100 * max(same, 1e-7), (same, different)


@pytest.mark.slow
def test_fit_recovers_known_parameters_within_5_percent():
    """Self-check: 'tracked' meshes from our own solver at known E and alpha are recovered."""
    from solver.mpm import GarmentMaterial, simulate_garment

    rest, faces, att, bar_faces, body, fps = sway_scene()
    truth = GarmentMaterial(youngs_modulus=2.5e5, rest_shape_alpha=0.97)
    tracked = simulate_garment(rest, faces, att, bar_faces, body, fps, [truth], dx=0.05, substeps=20,
                               check_depth=False).positions[0]
    result = fit_garment_physics(rest, faces, att, bar_faces, body, fps, tracked, GarmentMaterial(),
                                 dx=0.05, substeps=20, iterations=15)
    assert result.fit.iterations <= 30
    assert result.material.youngs_modulus == pytest.approx(truth.youngs_modulus, rel=0.05)
    # alpha starts 0.03 off (1.0): 5 % of alpha would pass unfitted, so demand a tenth of the gap.
    assert abs(result.material.rest_shape_alpha - truth.rest_shape_alpha) < 0.003
    # Deterministic: the same inputs give the same answer.
    again = fit_garment_physics(rest, faces, att, bar_faces, body, fps, tracked, GarmentMaterial(),
                                dx=0.05, substeps=20, iterations=15)
    assert again.material.youngs_modulus == result.material.youngs_modulus
    assert math.isfinite(result.fit.cost)
