"""Several garments in one model on one grid (solver.mpm.multi_garment), coupled.

* Two sheets dropped one above the other onto a sphere: in one coupled run their momenta meet on
  the shared grid and the upper sheet comes to rest on the lower one; two separate runs merged
  afterwards put both sheets in the same place (they interpenetrate).
* Per-part materials: two strips of different materials hung far apart in one coupled run move
  exactly like their two separate runs, and each sags by its own hand value.
"""

import numpy as np
import pytest

from solver.mpm import GarmentMaterial, SolverConfig, build_model, simulate_garment
from solver.mpm.material import PartMaterials
from solver.mpm.multi_garment import Garment, combine_garments, simulate_garments
from solver_scenes import CLOTH, barycentric, icosphere, sheet, static_frames, vertical_strip

DX = 0.03
R = 0.1  # sphere radius
N_FRAMES = 21  # 0.8 s at 25 fps
LOWER_Y, UPPER_Y = R + 0.09, R + 0.15  # both start clear of the sphere's contact band (> 1.5 dx)
UPPER = CLOTH.replace(density=300.0, youngs_modulus=8.0e4)  # a different cloth on top
G = 9.81


def radial_gap(lower, upper):
    """Upper minus lower distance from the sphere centre on the cap (within 35 deg of the top),
    pairing each upper vertex with the lower vertex in the nearest direction."""
    dl = lower / np.linalg.norm(lower, axis=1, keepdims=True)
    du = upper / np.linalg.norm(upper, axis=1, keepdims=True)
    nearest = np.argmax(du @ dl.T, axis=1)
    gap = np.linalg.norm(upper, axis=1) - np.linalg.norm(lower, axis=1)[nearest]
    return gap[du[:, 1] > np.cos(np.radians(35.0))]


@pytest.fixture(scope="module")
def two_sheets():
    sv, sf = icosphere(2, R)
    lo, f = sheet(10, 10, 0.27, 0.27, LOWER_Y)
    up, _ = sheet(10, 10, 0.27, 0.27, UPPER_Y)
    frames = static_frames(sv, N_FRAMES)
    garments = [Garment(lo, f, CLOTH, name="lower"), Garment(up, f, UPPER, name="upper")]
    coupled = simulate_garments(garments, sf, frames, 25.0, DX, 10)
    sep_lo = simulate_garment(lo, f, None, sf, frames, 25.0, [CLOTH], DX, 10)
    sep_up = simulate_garment(up, f, None, sf, frames, 25.0, [UPPER], DX, 10)
    return coupled, sep_lo, sep_up, garments


def test_coupled_upper_sheet_rests_on_the_lower(two_sheets):
    coupled, sep_lo, sep_up, _ = two_sheets
    assert coupled.success, coupled.result.first_failure(0)
    lo, up = coupled.positions(0), coupled.positions(1)
    gaps = [radial_gap(lo[n], up[n]) for n in range(N_FRAMES)]
    # the sheets land (frame 5: 0.2 s) and never pass through each other afterwards: the upper
    # one stays at least a quarter cell above the lower one everywhere on the cap
    assert min(g.min() for g in gaps[5:]) > 0.25 * DX, [round(float(g.min()), 4) for g in gaps]
    # and it rests there: on top of the lower sheet, within the contact band (not bounced off)
    assert gaps[-1].mean() < 1.5 * DX
    rms = np.sqrt((coupled.velocities(1) ** 2).sum(-1).mean(-1))
    assert rms.max() > 0.5 and rms[-1] < 0.02
    # the lower sheet still rests on the sphere, outside it
    assert np.linalg.norm(lo[-1], axis=1).min() > R


def test_separate_runs_merged_interpenetrate(two_sheets):
    """The control: without the coupling each sheet rests on the sphere by itself, so merged
    afterwards the two layers occupy the same place."""
    coupled, sep_lo, sep_up, _ = two_sheets
    assert sep_lo.success[0] and sep_up.success[0]
    gap_sep = radial_gap(sep_lo.positions[0, -1], sep_up.positions[0, -1])
    gap_cpl = radial_gap(coupled.positions(0)[-1], coupled.positions(1)[-1])
    # nowhere is the upper sheet a layer above the lower one (measured: 2.6-3.0 mm below it,
    # i.e. the layers crossed), while the coupled run keeps it > 1/4 cell above everywhere
    assert gap_sep.max() < 0.1 * DX, gap_sep
    assert gap_cpl.min() > gap_sep.max() + 0.25 * DX


def test_mass_and_momentum_bookkeeping(two_sheets):
    coupled, _, _, garments = two_sheets
    rest, faces, att, init, initv, mats, vr, tr = combine_garments(garments)
    model = build_model(rest, faces, [mats])
    vmass = model.vertex_mass.numpy()
    total = vmass.sum() + model.elem_mass.numpy().sum()
    expect = sum(g.material.density * g.material.thickness * 0.27 * 0.27 for g in garments)
    assert abs(total - expect) < 1e-5 * expect
    # each garment's vertices carry its own material's mass (3/4 of rho h A; 1/4 on elements)
    for g, (a, b) in zip(garments, vr):
        assert abs(vmass[a:b].sum() - 0.75 * g.material.density * g.material.thickness * 0.27 ** 2) < 1e-5
    # frame 1 (0.04 s): nothing has touched the sphere yet, so the total momentum is M g t
    v1 = coupled.result.velocities[0, 1].astype(np.float64)
    p_y = (vmass * v1[:, 1]).sum() / vmass.sum()
    assert abs(p_y + G * 0.04) < 1e-3 * G * 0.04
    assert np.abs((vmass[:, None] * v1).sum(0)[[0, 2]]).max() < 1e-6 * vmass.sum() * G * 0.04  # none sideways
    # once at rest on the sphere the momentum is gone (the collider absorbed it)
    v_end = coupled.result.velocities[0, -1].astype(np.float64)
    assert abs((vmass * v_end[:, 1]).sum() / vmass.sum()) < 0.02 * G * 0.04


# --------------------------------------------------------------------------- per-part materials

STRIP_A = GarmentMaterial(youngs_modulus=2.4e4, poissons_ratio=0.0, density=200.0, thickness=1.0e-3)
STRIP_B = GarmentMaterial(youngs_modulus=1.2e4, poissons_ratio=0.0, density=300.0, thickness=2.0e-3, friction_angle=30.0)
SDX = 0.04
L, W = 0.4, 0.08


def _strip(x_off):
    ny, nx = int(round(L / SDX)) + 1, int(round(W / SDX)) + 1
    v, f = vertical_strip(nx, ny, W, L, 1.0)
    v[:, 0] += x_off
    return v, f, nx, ny


def test_parts_keep_their_own_materials():
    """Two strips, different materials, 1 m apart (no shared grid node) in one coupled run: each
    moves exactly as in its own run, and each sags by its own 2 rho g l^2 / E (ratio 3)."""
    va, fa, nx, ny = _strip(-0.5)
    vb, fb, _, _ = _strip(0.5)
    tri = lambda x: np.array([[x - 0.5, 0.99, 0.0], [x + 0.5, 0.99, 0.0], [x, 1.5, 0.0]])
    body_v = np.concatenate([tri(-0.5), tri(0.5)])
    body_f = np.array([[0, 1, 2], [3, 4, 5]])
    top = np.arange(nx)
    att = lambda v, t: (top, np.full(nx, t), np.stack([barycentric(v[i], *body_v[3 * t:3 * t + 3]) for i in top]))
    frames = static_frames(body_v, 26)
    kw = dict(check_depth=False)  # the body is two open triangles: no inside to measure
    cfg = SolverConfig(damping=10.0, margin_cells=4)
    # 20 substeps a frame: above both strips' CFL bounds (13 and 10), so all three runs take 20
    coupled = simulate_garments([Garment(va, fa, STRIP_A, att(va, 0)), Garment(vb, fb, STRIP_B, att(vb, 1))],
                                body_f, frames, 25.0, SDX, 20, config=cfg, **kw)
    ra = simulate_garment(va, fa, att(va, 0), body_f, frames, 25.0, [STRIP_A], SDX, 20, config=cfg, **kw)
    rb = simulate_garment(vb, fb, att(vb, 1), body_f, frames, 25.0, [STRIP_B], SDX, 20, config=cfg, **kw)
    assert coupled.success and ra.success[0] and rb.success[0]
    assert (coupled.result.substeps == 20).all() and (ra.substeps == 20).all() and (rb.substeps == 20).all()
    sag = lambda p: p[-1].reshape(ny, nx, 3)[..., 1].mean(-1)
    ya, yb = sag(coupled.positions(0)), sag(coupled.positions(1))
    # elongation of the part below the pinned row's stencil, each by its own material
    da = (ya[2] - ya[-1]) - (L - 2 * SDX)
    db = (yb[2] - yb[-1]) - (L - 2 * SDX)
    hand = lambda m: 2 * m.density * G * (L - 2 * SDX) ** 2 / m.youngs_modulus
    assert da == pytest.approx(hand(STRIP_A), rel=0.05) and db == pytest.approx(hand(STRIP_B), rel=0.05), (da, db)
    assert db / da == pytest.approx(hand(STRIP_B) / hand(STRIP_A), rel=0.05)  # measured 2.999 for 3.0
    # one model on a shared grid changes nothing for garments that do not meet (float32 noise of
    # the different grid origins only)
    assert np.abs(coupled.positions(0) - ra.positions[0]).max() < 1e-5
    assert np.abs(coupled.positions(1) - rb.positions[0]).max() < 1e-5


def test_part_materials_refuse_bad_input():
    v, f = sheet(3, 3, 0.1, 0.1, 0.0)
    with pytest.raises(ValueError, match="body_friction"):
        PartMaterials((CLOTH, CLOTH.replace(body_friction=0.1)), np.zeros(len(f), int))
    with pytest.raises(ValueError, match="two parts"):
        build_model(v, f, [PartMaterials((CLOTH, UPPER), np.array([0] * 4 + [1] * 4))])  # a shared vertex
    with pytest.raises(ValueError, match="entries"):
        build_model(v, f, [PartMaterials((CLOTH, UPPER), np.zeros(3, int))])
