"""The fast paths give the same physics: merged/culled collider samples, fused node pass, the
tight CPU box."""

import numpy as np
import pytest
import warp as wp

from solver.mpm import GarmentMaterial, MPMSolver, SolverConfig, build_model, initial_state, make_control, simulate_garment
from solver.mpm import collider as col
from solver_scenes import CLOTH, icosphere, sheet, static_frames


def _drop(config, n_frames=8, mat=CLOTH, garment=None, dx=0.025, substeps=10):
    sv, sf = icosphere(2, 0.08)
    v, f = garment if garment is not None else sheet(11, 11, 0.24, 0.24, 0.11)
    return simulate_garment(v, f, None, sf, static_frames(sv, n_frames), 25.0, mat, dx, substeps, config=config)


def test_merged_samples_splat_the_same_sums():
    sv, sf = icosphere(3, 0.1)
    ids, bary = col.face_samples(sv, sf, np.arange(len(sf)), dx=0.02)
    mf, mb, start, gfaces = col.merge_samples(sf, ids, bary)
    assert start[-1] == ids.size and mf.size < 0.6 * ids.size  # corners/edges shared by faces merged
    x = sheet(5, 5, 0.3, 0.3, 0.0)[0] * 0.9  # garment mass everywhere near the sphere's middle
    model = build_model(np.concatenate([x + [0, dy, 0] for dy in np.linspace(-0.1, 0.1, 9)]), np.zeros((0, 3), int),
                        GarmentMaterial(), body_faces=sf)
    model.vertex_mass.fill_(1.0e-3)  # a particle cloud has no triangle mass
    out = []
    for merged in (False, True):
        solver = MPMSolver(model, 0.02, SolverConfig(margin_cells=4))
        state = initial_state(model, model.rest_vertices[0])
        solver.fit_grid(state)
        ctl = make_control(model, sv, np.tile([0.1, -0.2, 0.3], (len(sv), 1)))
        f, b = (mf, mb) if merged else (ids, bary)
        ctl.sample_face = wp.array(f, dtype=int)
        ctl.sample_bary = wp.array(b, dtype=wp.vec3)
        ctl.n_samples = int(f.size)
        if merged:
            ctl.group_start = wp.array(start, dtype=int)
            ctl.group_faces = wp.array(gfaces, dtype=int)
            ctl.active = wp.array(np.arange(mf.size, dtype=np.int32), dtype=int)
            ctl.n_active = wp.array(np.array([mf.size], dtype=np.int32), dtype=int)
        solver.transfer_p2g(state, 1e-4)
        # the sums before the fused node pass consumes (and clears) them
        kern = col.splat_merged_samples if merged else col.splat_body_samples
        ins = ([ctl.sample_face, ctl.sample_bary, ctl.group_start, ctl.group_faces, ctl.active, ctl.n_active] if merged
               else [ctl.sample_face, ctl.sample_bary])
        wp.launch(kern, dim=ctl.n_samples, inputs=ins + [model.body_faces, ctl.body_x, ctl.body_v, solver.origin, wp.vec3i(*solver.dims),
                                                         solver.dx, ctl.n_samples, solver.grid_mass],
                  outputs=[solver.col_weight, solver.col_velocity, solver.col_normal])
        out.append([a.numpy().copy() for a in (solver.col_weight, solver.col_velocity, solver.col_normal)])
    for a, b in zip(*out):
        assert np.abs(a).max() > 0
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5 * np.abs(a).max())


def test_near_points_mask_keeps_everything_within_radius():
    rng = np.random.default_rng(0)
    anchors = rng.uniform(-1, 1, (200, 3))
    pts = rng.uniform(-1.5, 1.5, (5000, 3))
    keep = col.near_points_mask(pts, anchors, 0.1)
    d = np.abs(pts[:, None, :] - anchors[None]).max(-1).min(1)
    assert keep[d <= 0.1].all()  # never drops a point within the radius (L-inf)
    assert not keep[d > 0.2 + 1e-9].any()  # and keeps nothing beyond twice the radius


def test_culled_merged_fused_step_equals_plain_path():
    fast = _drop(SolverConfig(margin_cells=4))
    plain = _drop(SolverConfig(margin_cells=4, cull_samples=False, merge_samples=False))
    assert fast.success.all() and plain.success.all()
    assert max(fast.timing["collider_samples_splatted"]) < max(plain.timing["collider_samples_splatted"])
    np.testing.assert_allclose(fast.positions, plain.positions, atol=1e-5)


def test_tight_cpu_box_equals_wide_box():
    """CPU defaults (margin 3, re-centre every 2 substeps) change the box, not the result."""
    tight = _drop(None)
    wide = _drop(SolverConfig(margin_cells=6, recenter_every=10))
    assert tight.timing["grid_nodes_per_instance"] < wide.timing["grid_nodes_per_instance"]
    assert all(w == "" for w in tight.warnings[0])  # no vertex came near the grid border
    np.testing.assert_allclose(tight.positions, wide.positions, atol=1e-5)


def _count_host_reads(monkeypatch, substeps):
    calls = {"n": 0}
    orig = wp.array.numpy

    def counting(self, *a, **kw):
        calls["n"] += 1
        return orig(self, *a, **kw)

    monkeypatch.setattr(wp.array, "numpy", counting)
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(11, 11, 0.24, 0.24, 0.11)
    r = simulate_garment(v, f, None, sf, static_frames(sv, 2), 25.0, CLOTH, 0.025, substeps, config=SolverConfig(margin_cells=4))
    monkeypatch.setattr(wp.array, "numpy", orig)
    return calls["n"], int(r.substeps[0])


def test_no_host_reads_inside_the_substep_loop(monkeypatch):
    """Host reads per frame grow only with the grid-size checks (every check_every = 50
    substeps: speed + box = 3 reads), not with the substeps (GPU: no per-substep round trips)."""
    n_100, s_100 = _count_host_reads(monkeypatch, 100)
    n_400, s_400 = _count_host_reads(monkeypatch, 400)
    assert (s_100, s_400) == (100, 400)
    assert n_400 - n_100 <= 3 * (400 - 100) // 50
    assert n_400 < 40


@pytest.mark.skipif(not wp.is_cuda_available(), reason="needs a CUDA device")
def test_cuda_graph_replay_equals_plain_launches():
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(11, 11, 0.24, 0.24, 0.11)
    args = (v, f, None, sf, static_frames(sv, 4), 25.0, CLOTH, 0.025, 20)
    g = simulate_garment(*args, device="cuda:0", config=SolverConfig(margin_cells=4))
    p = simulate_garment(*args, device="cuda:0", config=SolverConfig(margin_cells=4, cuda_graphs=False))
    assert g.timing["graph_launches"] > 0 and p.timing["graph_launches"] == 0
    np.testing.assert_allclose(g.positions, p.positions, atol=1e-4)
