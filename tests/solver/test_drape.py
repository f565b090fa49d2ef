"""A sheet dropped on a static sphere mesh: comes to rest on it, never deeper than dx inside.

The same scene, run as a batch of two instances (anisotropic, isotropic), measures the
anisotropic model's bounds and the isotropic ablation's artefact.
"""

import numpy as np
import pytest

from solver.mpm import SolverConfig, simulate_garment
from solver_scenes import CLOTH, icosphere, normal_stretch, sheet, static_frames

DX = 0.02
N_FRAMES = 31  # 1.2 s at 25 fps
CORNERS = [0, 15, 240, 255]  # (0, 255) lie on the triangulation's diagonal, (15, 240) across it


@pytest.fixture(scope="module")
def drape():
    sv, sf = icosphere(3, 0.1)
    v, f = sheet(16, 16, 0.3, 0.3, 0.125)
    mats = [CLOTH, CLOTH.replace(isotropic=True)]
    r = simulate_garment(v, f, None, sf, static_frames(sv, N_FRAMES), 25.0, mats, DX, 10, config=SolverConfig(margin_cells=4))
    return r, v, f, sv


def test_sheet_on_sphere_comes_to_rest_outside(drape):
    r, v, f, sv = drape
    assert r.success[0], r.first_failure(0)
    assert r.timing["grid_nodes_per_instance"] <= 1.2 * 32**3
    rms = np.sqrt((r.velocities[0] ** 2).sum(-1).mean(-1))
    assert rms.max() > 0.3  # it fell
    assert rms[-1] < 0.01 and rms[-1] < rms[-6]  # at rest and still settling, not oscillating
    assert r.max_depth[0].max() <= DX  # never deeper than one grid spacing inside the body
    radial = np.linalg.norm(r.positions[0, -1], axis=1)
    assert radial.min() > 0.1  # the collider even keeps it outside the surface (band ~1.5 dx)
    assert r.positions[0, -1, :, 1].max() < 0.125 + 1.5 * DX  # resting on top, not bounced off
    # the free corners hang down beside the sphere
    assert r.positions[0, -1, CORNERS, 1].max() < 0.03


def test_anisotropic_bounds_stretch_and_normal_compression(drape):
    r, v, f, _ = drape
    assert r.max_edge_stretch[0].max() < 1.10
    r33 = normal_stretch(r.positions[0, -1], f, r.final_d3[0])
    assert r33.min() > 0.35  # kappa bounds the thickness compression where it presses on the body
    assert r33.max() < 1.0 + 1e-4  # return mapping: the layer never carries normal tension


def test_isotropic_artefact_sticky_thickness_direction(drape):
    """Named artefact: with fixed-corotated on the full F the thickness direction is elastic in
    tension and shear, so the sheet sticks instead of sliding/separating: normal tension appears
    (r33 > 1, forbidden by the anisotropic return mapping), the drape is shallower and it depends
    on the triangulation direction (corners on the diagonal vs across it differ)."""
    r, v, f, _ = drape
    assert r.success[1]  # stable: the artefact is physical, not a blow-up
    r33_iso = normal_stretch(r.positions[1, -1], f, r.final_d3[1])
    assert r33_iso.max() > 1.005
    y_aniso = r.positions[0, -1, CORNERS, 1]
    y_iso = r.positions[1, -1, CORNERS, 1]
    assert y_iso.mean() > y_aniso.mean() + 0.002  # shallower drape
    asym = lambda y: abs(y[[0, 3]].mean() - y[[1, 2]].mean())
    assert asym(y_iso) > 3.0 * asym(y_aniso) and asym(y_iso) > 0.002
