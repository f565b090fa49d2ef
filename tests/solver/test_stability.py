"""Hard cases: every frame finite and reported; the solver subdivides what the caller asks."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from solver.mpm import GarmentMaterial, SolverConfig, simulate_garment
from solver_scenes import CLOTH, icosphere, sheet, static_frames

CFG = SolverConfig(margin_cells=4)


def _sphere_drop(mat=CLOTH, substeps=10, n_frames=16, body=None, garment=None, **kw):
    sv, sf = body if body is not None else icosphere(2, 0.08)
    v, f = garment if garment is not None else sheet(11, 11, 0.24, 0.24, 0.11)
    return simulate_garment(v, f, None, sf, static_frames(sv, n_frames), 25.0, mat, 0.025, substeps, config=CFG, **kw), v, f


def test_one_substep_request_is_subdivided_by_cfl():
    r, v, f = _sphere_drop(substeps=1)
    assert (r.substeps > 1).all()  # elastic + velocity CFL forced subdivision
    frame_dt = 1.0 / 25.0
    assert np.all(frame_dt / r.substeps <= r.timing["elastic_dt"] * (1 + 1e-9))
    assert r.success.all(), r.first_failure()
    assert all(w == "" for w in r.warnings[0])  # no speed clamp was needed


def test_too_large_dt_without_subdivision_would_fail():
    """Control for the test above: forcing dt = 1/25 s (no CFL) is unstable on the same scene."""
    cfg = SolverConfig(margin_cells=4, elastic_cfl=1e9, cfl=1e9)
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(11, 11, 0.24, 0.24, 0.11)
    r = simulate_garment(v, f, None, sf, static_frames(sv, 16), 25.0, CLOTH, 0.025, 1, config=cfg)
    assert (r.substeps == 1).all()
    assert np.isfinite(r.positions).all()  # even then nothing non-finite is written ...
    bad = (~r.ok[0]) | np.array([w != "" for w in r.warnings[0]])
    assert bad.any()  # ... but the frames are flagged


def test_self_intersecting_body_does_not_break_collider():
    a_v, a_f = icosphere(2, 0.08, center=(-0.04, 0.0, 0.0))
    b_v, b_f = icosphere(2, 0.08, center=(0.04, 0.0, 0.0))
    body = (np.concatenate([a_v, b_v]), np.concatenate([a_f, b_f + len(a_v)]))  # two overlapping shells
    r, v, f = _sphere_drop(body=body)
    assert r.success.all(), r.first_failure()
    assert np.isfinite(r.positions).all()
    assert r.positions[0, -1, :, 1].max() > 0.08  # held up by the body, not fallen through


def test_zero_area_and_sliver_triangles_stay_finite():
    v, f = sheet(11, 11, 0.24, 0.24, 0.11)
    v = np.concatenate([v, v[[60]], v[[60]] + [1e-7, 0, 0], v[[61]] + [0, 0, 1e-6]])
    n = len(v)
    f = np.concatenate([f, [[n - 3, n - 2, 60]], [[60, 61, n - 1]]])  # zero-area and sliver
    # make a sliver inside the mesh too: squash one vertex onto its neighbour's edge
    v[12] = 0.5 * (v[11] + v[13]) + [0.0, 0.0, 1e-5]
    r, _, _ = _sphere_drop(garment=(v, f))
    assert np.isfinite(r.positions).all() and np.isfinite(r.velocities).all()
    assert r.success.all(), r.first_failure()


@pytest.mark.parametrize("scale", [1e-2, 1e2])
def test_youngs_modulus_range(scale):
    r, _, _ = _sphere_drop(mat=CLOTH.replace(youngs_modulus=CLOTH.youngs_modulus * scale), n_frames=11)
    assert r.success.all(), r.first_failure()
    if scale > 1:
        assert r.substeps.min() > 50  # the stiff cloth forced a smaller dt by the wave speed


def test_teleporting_body_is_survived_and_reported_state_finite():
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(11, 11, 0.24, 0.24, 0.11)
    frames = static_frames(sv, 12)
    frames[6:] += np.array([0.10, 0.0, 0.0])  # tracking glitch: 10 cm jump between two frames
    r = simulate_garment(v, f, None, sf, frames, 25.0, CLOTH, 0.025, 10, config=CFG)
    assert np.isfinite(r.positions).all()
    # 2.5 m/s body speed in that frame: the body moves at most cfl*dx per substep
    assert 2.5 / (25.0 * r.substeps[5]) <= CFG.cfl * 0.025 + 1e-12
    assert r.success.all(), r.first_failure()


def test_garment_starting_inside_body_does_not_sink_further():
    """The projection only removes approaching velocity: a garment that starts 2 cm inside stays
    within that depth (it is not pushed out; at dx = 2.5 cm that still counts as a success)."""
    sv, sf = icosphere(3, 0.1)
    v, f = sheet(11, 11, 0.24, 0.24, 0.08)  # starts 2 cm inside the sphere's top
    r = simulate_garment(v, f, None, sf, static_frames(sv, 11), 25.0, CLOTH, 0.025, 10, config=CFG)
    assert np.isfinite(r.positions).all()
    assert r.max_depth[0, 0] > 0.015  # the probe sees it inside at the start
    assert r.max_depth[0].max() < r.max_depth[0, 0] + 0.003
    assert r.success[0], r.first_failure(0)


def test_failed_frame_is_reported_with_reason():
    """A garment deep inside the body (10 cm, 4 dx) must be flagged with the frame and the reason."""
    sv, sf = icosphere(3, 0.1)
    v, f = sheet(5, 5, 0.05, 0.05, 0.0)  # at the sphere's centre
    r = simulate_garment(v, f, None, sf, static_frames(sv, 4), 25.0, CLOTH, 0.025, 10, config=CFG)
    assert not r.success[0]
    frame, why = r.first_failure(0)
    assert frame == 0 and "inside the body" in why, why
    assert not r.ok[0].any()
    assert np.isfinite(r.positions).all()


def test_garment_2cm_inside_at_fine_dx_needs_and_gets_push_out():
    """At dx = 1 cm a garment given 2 cm inside fails frame 0 by DESIGN's rule; the start-up
    push-out moves it to the surface and the run then succeeds."""
    sv, sf = icosphere(3, 0.1)
    v, f = sheet(13, 13, 0.12, 0.12, 0.08)  # its middle is 2 cm inside the sphere's top
    frames = static_frames(sv, 4)
    plain = simulate_garment(v, f, None, sf, frames, 25.0, CLOTH, 0.01, 10, config=CFG)
    assert not plain.ok[0, 0] and "inside the body" in plain.reasons[0][0]
    fixed = simulate_garment(v, f, None, sf, frames, 25.0, CLOTH, 0.01, 10, config=CFG, resolve_initial_penetration=True)
    assert fixed.timing["pushed_out_vertices"] > 0
    assert fixed.max_depth[0, 0] == 0.0
    assert fixed.success[0], fixed.first_failure(0)
    assert fixed.max_edge_stretch[0].max() < 1.5


def test_faces_larger_than_dx_splat_enough_samples():
    """A floor of two 4 m triangles (160 dx): corners alone would let the sheet fall through."""
    from solver.mpm.collider import face_samples

    floor_v = np.array([[-2.0, 0.0, -2.0], [2.0, 0.0, -2.0], [2.0, 0.0, 2.0], [-2.0, 0.0, 2.0]])
    floor_f = np.array([[0, 2, 1], [0, 3, 2]])  # normals +Y
    lo, hi = np.array([-0.3, -0.1, -0.3]), np.array([0.3, 0.1, 0.3])
    ids, bary = face_samples(floor_v, floor_f, np.arange(2), dx=0.025, lo=lo, hi=hi)
    pts = np.einsum("si,sij->sj", bary, floor_v[floor_f[ids]])
    assert np.all((pts >= lo) & (pts <= hi))  # only the part of the floor near the garment
    probe = np.stack(np.meshgrid(np.linspace(-0.29, 0.29, 30), [0.0], np.linspace(-0.29, 0.29, 30)), -1).reshape(-1, 3)
    gap, _ = cKDTree(pts).query(probe)
    assert gap.max() <= 0.5 * 0.025  # no hole wider than half a cell anywhere under the garment
    v, f = sheet(11, 11, 0.24, 0.24, 0.1)
    r = simulate_garment(v, f, None, floor_f, static_frames(floor_v, 16), 25.0, CLOTH, 0.025, 10, config=CFG, check_depth=False)
    y = r.positions[0, -1, :, 1]
    assert y.min() > 0.0 and y.max() < 0.05  # resting on the floor (contact band ~1-1.5 dx)
    assert np.sqrt((r.velocities[0, -1] ** 2).sum(-1).mean()) < 0.02
