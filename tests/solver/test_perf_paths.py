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
        assert (ctl.group_start is not None) == merged
        solver.splat_body(state, ctl)
        out.append([a.numpy().copy() for a in (solver.col_vw, solver.col_n)])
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


def test_stencil_lanes_split_the_scatter_without_changing_it():
    """Several threads per particle (the GPU's layout) sum the same contributions as the loop:
    vertex and element P2G, the collider splat and the attachment splat (a sheet pinned by one
    corner to the sphere it falls on)."""
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(11, 11, 0.24, 0.24, 0.11)
    top = int(np.argmax(sv[sf].mean(axis=1)[:, 1]))
    pin = int(np.argmin(np.linalg.norm(v - sv[sf[top]].mean(axis=0), axis=1)))
    attachment = ([pin], [top], [[1 / 3, 1 / 3, 1 / 3]], [0.03])

    def run(lanes, splat_lanes=None):
        return simulate_garment(v, f, attachment, sf, static_frames(sv, 6), 25.0, CLOTH, 0.025, 10,
                                config=SolverConfig(margin_cells=4, stencil_lanes=lanes, splat_lanes=splat_lanes))

    one = run(1)
    assert one.success.all()
    # the body splat's lanes apart from P2G's (splat_lanes) in both directions
    for lanes, splat_lanes in ((4, None), (27, None), (1, 9), (9, 27)):
        split = run(lanes, splat_lanes)
        assert split.success.all()
        np.testing.assert_allclose(split.positions, one.positions, atol=1e-5)


@pytest.mark.parametrize("factor", [1.1, 1.5])
def test_an_outgrown_grid_grows_by_the_growth_factor(factor):
    """An axis the garment no longer fits grows to max(need, growth_factor x its size); an
    axis that still fits keeps its size."""
    v, f = sheet(6, 6, 0.2, 0.2, 0.0)
    model = build_model(v, f, [CLOTH])
    solver = MPMSolver(model, 0.02, SolverConfig(margin_cells=2, growth_factor=factor))
    state = initial_state(model, v)
    solver.fit_grid(state)
    before = np.asarray(solver.dims)
    solver.fit_grid(state, expected_growth=0.03)  # 2 more cells a side than the first fit
    after = np.asarray(solver.dims)
    need = before + 4
    assert np.all(after >= need)
    assert np.all(after == np.maximum(need, np.ceil(before * factor).astype(int)))


def test_first_box_headroom_widens_only_the_first_box():
    """first_box_headroom h: the first allocation is ceil(h x need) an axis; a later fit that
    still fits keeps it; and the wider box moves the cloth as the tight one does (the grid
    follows the garment: only where its nodes lie changes, so float rounding)."""
    v, f = sheet(6, 6, 0.2, 0.2, 0.0)
    model = build_model(v, f, [CLOTH])
    dims = {}
    for h in (1.0, 1.6):
        solver = MPMSolver(model, 0.02, SolverConfig(margin_cells=2, first_box_headroom=h))
        state = initial_state(model, v)
        solver.fit_grid(state)
        dims[h] = np.asarray(solver.dims)
        solver.fit_grid(state, expected_growth=0.02)
        assert np.all(np.asarray(solver.dims) == dims[h]) == (h > 1.0)
    assert np.all(dims[1.6] == np.ceil(dims[1.0] * 1.6).astype(int))
    tight = _drop(SolverConfig(first_box_headroom=1.0), n_frames=4)
    wide = _drop(SolverConfig(first_box_headroom=1.6), n_frames=4)
    assert wide.timing["grid_nodes_per_instance"] > 1.5 * tight.timing["grid_nodes_per_instance"]  # the tight box, after its growths
    assert np.abs(tight.positions[:, -1] - tight.positions[:, 0]).max() > 0.01
    np.testing.assert_allclose(tight.positions, wide.positions, atol=1e-5)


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


def _touched_samples(solver, control):
    """Samples of the whole merged set whose B-spline stencil (at the body's current position)
    holds a node with garment mass on some instance's grid: the ones that splat this substep."""
    faces = solver.model.body_faces_np
    face = control.sample_face.numpy()
    bary = control.sample_bary.numpy().astype(np.float64)
    bx = control.body_x.numpy().astype(np.float64)
    p = np.einsum("si,sij->sj", bary, bx[faces[face]])
    mass = solver.node_mass().reshape((solver.model.n_instances,) + tuple(solver.dims))
    dims = np.asarray(solver.dims)
    offs = np.stack(np.meshgrid([0, 1, 2], [0, 1, 2], [0, 1, 2], indexing="ij"), -1).reshape(-1, 3)
    touched = np.zeros(face.size, dtype=bool)
    for b, o in enumerate(solver.origin.numpy().astype(np.float64)):
        nodes = np.floor((p - o) / solver.dx - 0.5).astype(np.int64)[:, None, :] + offs[None]  # (S, 27, 3)
        inside = np.all((nodes >= 0) & (nodes < dims), axis=2)
        q = np.where(inside[..., None], nodes, 0)
        touched |= (inside & (mass[b][q[..., 0], q[..., 1], q[..., 2]] > 0)).any(axis=1)
    return touched


def _selection_run(monkeypatch):
    """A sheet falling onto a rising sphere much larger than it (most of the body is far from the
    garment). Records per frame: the device selection, the former numpy rule (box + near_points_mask
    on the same inputs) and the samples that touched garment mass in any substep."""
    from solver.mpm import frame_device as fdm
    from solver.mpm import solver as sm

    sv, sf = icosphere(3, 0.3, center=(0.0, -0.3, 0.0))
    v, f = sheet(9, 9, 0.16, 0.16, 0.03)
    frames = np.stack([sv + [0.0, 0.02 * n, 0.0] for n in range(6)])  # 0.5 m/s up into the sheet
    rec = {"active": [], "old": [], "touched": [], "reach": [], "size": None}
    select, update = fdm.FrameDevice.select, sm.MPMSolver.grid_update

    def select_and_record(self, samples, x, x_lo, x_hi, pad, radius, use_near, control):
        select(self, samples, x, x_lo, x_hi, pad, radius, use_near, control)
        n = int(samples.n_active.numpy()[0])
        rec["active"].append(samples.active.numpy()[:n].copy())
        rec["size"] = samples.size
        pts = samples.positions(control.body_x.numpy().astype(np.float64))
        lo, hi = self.box.numpy()
        keep = np.all((pts >= lo - pad) & (pts <= hi + pad), axis=1)
        xs = x.numpy().reshape(self.b, -1, 3)
        anchors = np.concatenate([xs.reshape(-1, 3), xs[:, self.model.faces_np].mean(axis=2).reshape(-1, 3)])
        rec["old"].append(keep & col.near_points_mask(pts, anchors, radius))
        if use_near:  # the kept samples' L-inf distance to the nearest anchor, against the radius
            kept = pts[rec["active"][-1]]
            gap = np.abs(kept[:, None, :] - anchors[None, :, :]).max(axis=2).min(axis=1) if kept.size else np.zeros(0)
            rec["reach"].append(float(gap.max(initial=0.0)) / radius)
        rec["touched"].append(np.zeros(samples.size, dtype=bool))

    def update_and_record(self, state, control, dt, gravity=None):
        if control is not None and rec["touched"]:
            rec["touched"][-1] |= _touched_samples(self, control)
        return update(self, state, control, dt, gravity)

    monkeypatch.setattr(fdm.FrameDevice, "select", select_and_record)
    monkeypatch.setattr(sm.MPMSolver, "grid_update", update_and_record)
    r = simulate_garment(v, f, None, sf, frames, 25.0, CLOTH, 0.025, 10, config=SolverConfig(margin_cells=4))
    monkeypatch.undo()
    return r, rec


def test_device_selection_keeps_every_sample_that_reaches_garment_mass(monkeypatch):
    """Inclusion, not a snapshot: every sample of the run's merged set that touches a node with
    garment mass in some substep of a frame (and so every such sample the former numpy rule
    kept) is in that frame's device-selected active list; the list is ascending (the order the
    host rule produced) and the same run to run."""
    from solver.mpm import frame_device as fdm

    r, rec = _selection_run(monkeypatch)
    assert r.success.all()
    touched_any = 0
    for active, old, touched in zip(rec["active"], rec["old"], rec["touched"]):
        keep = np.zeros(rec["size"], dtype=bool)
        keep[active] = True
        assert np.all(np.diff(active) > 0)  # ascending: prefix-sum compaction, no atomic order
        assert keep[touched].all(), np.nonzero(touched & ~keep)[0]
        assert keep[old & touched].all()
        touched_any += int(touched.sum())
        assert active.size < 0.5 * rec["size"]  # the far side of the sphere is culled
    assert touched_any > 0  # the body did reach the sheet
    # and tight: cubes of radius / k dilated by k cubes keep nothing beyond radius (1 + 1/k)
    assert rec["reach"] and max(rec["reach"]) <= (1.0 + 1.0 / fdm.OCC_CUBES_PER_RADIUS) * 1.001 + 1e-4, rec["reach"]
    _, again = _selection_run(monkeypatch)
    assert all(np.array_equal(a, b) for a, b in zip(rec["active"], again["active"]))


def test_device_checks_equal_host_checks():
    """Edge stretch and depth reduced on the device equal the numpy/host probe numbers, frame by
    frame with a body that moves (the checks run a frame late, on the body of the frame they
    check: the probe keeps two frames' bodies)."""
    from solver.mpm.simulate import BodyDepthProbe, edge_stretch

    sv, sf = icosphere(2, 0.08)
    v, f = sheet(11, 11, 0.24, 0.24, 0.0)  # through the sphere: vertices inside the body
    frames = np.stack([sv + [0.0, 0.01 * n, 0.0] for n in range(4)])  # rising through the sheet
    r = simulate_garment(v, f, None, sf, frames, 25.0, [CLOTH, CLOTH.replace(density=300.0)], 0.025, 10,
                         config=SolverConfig(margin_cells=4))
    model = build_model(v, f, [CLOTH, CLOTH.replace(density=300.0)], body_faces=sf)
    probe = BodyDepthProbe(sf, len(sv), "cpu")
    for b in range(2):
        for n in range(4):
            x = r.positions[b, n]
            assert r.max_edge_stretch[b, n] == edge_stretch(x, model.edges_np, model.rest_edge_len[b])
            d = probe.depths(frames[n], wp.array(x, dtype=wp.vec3))
            assert r.max_depth[b, n] == float(d.max())
            if n:  # and not the body of a neighbouring frame
                assert float(d.max()) != float(probe.depths(frames[n - 1], wp.array(x, dtype=wp.vec3)).max())
    assert not r.ok[:, 0].any() and "inside the body" in r.reasons[0][0]


def test_streamed_body_frames_equal_resident(monkeypatch):
    """A long body sequence is streamed to the device two frames at a time: same result."""
    from solver.mpm import frame_device as fdm

    sv, sf = icosphere(2, 0.08)
    frames = np.stack([sv + [0.0, 0.004 * n, 0.0] for n in range(4)])
    v, f = sheet(9, 9, 0.2, 0.2, 0.1)
    args = (v, f, None, sf, frames, 25.0, CLOTH, 0.025, 10)
    resident = simulate_garment(*args, config=SolverConfig(margin_cells=4))
    monkeypatch.setattr(fdm.BodyFrames, "MAX_RESIDENT_BYTES", 0)
    streamed = simulate_garment(*args, config=SolverConfig(margin_cells=4))
    assert np.array_equal(resident.positions, streamed.positions)
    assert resident.timing["collider_samples_splatted"] == streamed.timing["collider_samples_splatted"]


@pytest.mark.parametrize("listed", [False, True])
def test_p2g_flags_every_node_block_it_writes(listed):
    """The node pass visits only flagged blocks: every node that P2G gave mass must lie in one,
    on each instance's grid (two instances, garments at different places). With block_list, P2G
    lists each flagged block exactly once."""
    v, f = sheet(9, 9, 0.2, 0.2, 0.0)
    model = build_model(v, f, [GarmentMaterial(), GarmentMaterial()])
    solver = MPMSolver(model, 0.02, SolverConfig(margin_cells=5, node_blocks=True, block_list=listed))
    state = initial_state(model, np.stack([v, v + [0.03, 0.05, -0.02]]))
    solver.fit_grid(state)
    solver.transfer_p2g(state, 1e-4)
    b, bd = model.n_instances, solver.block_dims
    mass = solver.node_mass().reshape((b,) + tuple(solver.dims))
    flag_array, block_list, block_base, count = solver._p2g_blocks()
    flags = flag_array.numpy().reshape((b,) + bd).astype(bool)
    massed = np.argwhere(mass > 0)
    assert len(massed) > 100
    blocks = massed.copy()
    blocks[:, 1:] //= 4
    assert flags[tuple(blocks.T)].all()
    assert flags.mean() < 0.8  # and the flags are not simply all set
    if listed:
        listed_blocks = block_list.numpy()[: int(count.numpy()[0])]
        assert len(np.unique(listed_blocks)) == len(listed_blocks)
        assert set(listed_blocks.tolist()) == set(np.flatnonzero(flags.ravel()).tolist())
        # each listed block's instance and first node, as the node pass reads them
        inst, bi, bj, bk = np.unravel_index(listed_blocks, (b,) + bd)
        np.testing.assert_array_equal(block_base.numpy()[: len(listed_blocks)], np.stack([inst, 4 * bi, 4 * bj, 4 * bk], axis=1))


@pytest.mark.parametrize("listed", [False, True])
def test_block_node_pass_gives_the_same_motion(listed):
    """Visiting only flagged node blocks (the CUDA default; with block_list, walking the list P2G
    made) moves the cloth exactly as the pass over every node does (the CPU default): the other
    nodes hold nothing."""
    a = _drop(SolverConfig(node_blocks=False), n_frames=4)
    b = _drop(SolverConfig(node_blocks=True, block_list=listed), n_frames=4)
    assert a.success.all() and b.success.all()
    assert np.abs(a.positions[:, -1] - a.positions[:, 0]).max() > 0.01  # it fell onto the sphere
    np.testing.assert_array_equal(a.positions, b.positions)


def _assert_same_drop(option: str):
    """The 4-frame drop with `option` off and on: both succeed, the sheet moves, and positions
    and normal columns are bitwise the same."""
    a = _drop(SolverConfig(**{option: False}), n_frames=4)
    b = _drop(SolverConfig(**{option: True}), n_frames=4)
    assert a.success.all() and b.success.all()
    assert np.abs(a.positions[:, -1] - a.positions[:, 0]).max() > 0.01
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.final_d3, b.final_d3)


def test_stress_computed_in_the_element_update_gives_the_same_motion():
    """fused_stress: the element update computes the next substep's element forces from its own
    result, which is the state the next element_stress launch would read: the same motion, and
    the first substep (no previous update) still gets its forces."""
    _assert_same_drop("fused_stress")


def test_gathers_with_their_loads_first_give_the_same_motion():
    """gather_prefetch: the 27 loads of a gather written before its sums (in the same order of
    sums): bitwise the motion and normal columns of the plain gather."""
    _assert_same_drop("gather_prefetch")


def test_prepared_samples_give_the_same_motion():
    """prepared_samples: each merged collider sample's point, velocity and normal sum computed
    once a substep, then splatted, gives the motion of the splat that sums them per lane."""
    a = _drop(SolverConfig(prepared_samples=False, stencil_lanes=9), n_frames=4)
    b = _drop(SolverConfig(prepared_samples=True, stencil_lanes=9), n_frames=4)
    assert a.success.all() and b.success.all()
    assert np.abs(a.positions[:, -1] - a.positions[:, 0]).max() > 0.01
    np.testing.assert_array_equal(a.positions, b.positions)


@pytest.mark.parametrize("option", [dict(particle_block=48), dict(particle_block=2048), dict(gather_block=32), dict(gather_block=3),
                                    dict(stencil_lanes=0), dict(first_box_headroom=0.5),
                                    dict(splat_lanes=28), dict(growth_factor=1.0)])
def test_launch_shape_settings_are_checked(option):
    """A launch shape the device cannot run is refused with the setting's name (gather_block=32
    needs CUDA; a block must be a multiple of a 32-thread warp, at most 1024 threads)."""
    v, f = sheet(4, 4, 0.1, 0.1, 0.1)
    model = build_model(v, f, [CLOTH])
    with pytest.raises(ValueError, match=next(iter(option))):
        MPMSolver(model, 0.02, SolverConfig(**option))


@pytest.mark.parametrize("cap", [10**9, 2000, 500])
def test_occupancy_cubes_cover_the_radius_even_when_coarsened(monkeypatch, cap):
    """The dilation (reach cubes of edge c) covers the selection radius, the span holds the
    anchors' cubes plus the dilation on each side, and coarsened cubes (a box beyond
    MAX_OCC_CELLS) dilate by fewer cubes rather than by the same count of larger ones."""
    from solver.mpm import frame_device as fdm

    monkeypatch.setattr(fdm, "MAX_OCC_CELLS", cap)
    for extent, radius in [((0.5, 1.5, 0.4), 0.05), ((5.0, 0.1, 2.0), 0.02), ((0.0, 0.0, 0.0), 0.1)]:
        c, span, reach = fdm.occupancy_cube(np.array(extent), radius)
        assert reach * c >= radius and 1 <= reach <= fdm.OCC_CUBES_PER_RADIUS
        assert (reach - 1) * c < radius  # no more cubes than the radius needs
        assert np.all(span == np.floor(np.array(extent) / c).astype(int) + 2 * reach + 1)


def test_morton_renumbered_particles_give_the_same_motion():
    """morton_particles: the solver runs on the garment renumbered in a Morton order of the rest
    pose and hands the result back in the caller's order. Two strips of different materials
    (PartMaterials) hang from an attachment in one mesh: a lost mapping of the attachment, of the
    triangles' parts or of the result would move them visibly (the materials differ 1.5x in
    density, 2x in stiffness); the same run in mesh order agrees to float rounding."""
    from solver.mpm.multi_garment import Garment, combine_garments
    from solver.mpm.simulate import morton_renumbering
    from solver_scenes import barycentric, vertical_strip

    soft = CLOTH.replace(youngs_modulus=1.2e4, density=300.0)
    ny, nx = 9, 4
    strips, body_v = [], []
    for i, x_off in enumerate((-0.05, 0.06)):
        v, f = vertical_strip(nx, ny, 0.09, 0.32, 1.0)
        v[:, 0] += x_off
        body_v.append([[x_off - 0.3, 0.99, 0.0], [x_off + 0.3, 0.99, 0.0], [x_off, 1.5, 0.0]])
        top = np.arange(nx)
        att = (top, np.full(nx, i), np.stack([barycentric(v[j], *np.array(body_v[i])) for j in top]))
        strips.append(Garment(v, f, CLOTH if i == 0 else soft, att))
    rest, faces, att, _, _, mats, _, _ = combine_garments(strips)
    order, face_order, _, _ = morton_renumbering(rest, faces, 0.04)
    assert (order != np.arange(len(order))).any() and (face_order != np.arange(len(face_order))).any()
    body_v, body_f = np.concatenate(body_v), np.array([[0, 1, 2], [3, 4, 5]])
    run = lambda cfg: simulate_garment(rest, faces, att, body_f, static_frames(body_v, 6), 25.0, [mats], 0.04, 20,
                                       config=cfg, check_depth=False)
    a = run(SolverConfig(damping=10.0, margin_cells=4))
    b = run(SolverConfig(damping=10.0, margin_cells=4, morton_particles=True))
    assert a.success.all() and b.success.all()
    assert np.abs(a.positions[:, -1] - a.positions[:, 0]).max() > 0.005  # the strips sag
    np.testing.assert_array_equal(b.positions[:, :, att[0]], a.positions[:, :, att[0]])  # pinned where they were
    np.testing.assert_allclose(b.positions, a.positions, atol=2e-6)
    np.testing.assert_allclose(b.final_d3, a.final_d3, atol=1e-4)


@pytest.mark.parametrize("per_vertex", [False, True])
def test_morton_renumbered_particles_take_initial_velocities_in_the_callers_order(per_vertex):
    """Initial velocities, broadcast (3,) or per vertex (V, 3) and different per vertex, reach the
    same vertices after the renumbering."""
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(7, 7, 0.2, 0.2, 0.15)
    vel = np.array([0.3, 0.0, 0.0]) if not per_vertex else np.stack([0.5 * v[:, 2], np.zeros(len(v)), -0.5 * v[:, 0]], 1)

    def run(morton):
        return simulate_garment(v, f, None, sf, static_frames(sv, 3), 25.0, CLOTH, 0.025, 10, initial_velocities=vel,
                                config=SolverConfig(morton_particles=morton))

    a, b = run(False), run(True)
    assert a.success.all() and b.success.all()
    np.testing.assert_allclose(b.velocities[:, 0], a.velocities[:, 0], atol=0)
    np.testing.assert_allclose(b.positions, a.positions, atol=1e-6)


def test_point_bounds_and_max_speed_match_the_plain_numpy_reductions():
    """The per-frame host reductions on contiguous rows give numpy's own min/max exactly and the
    largest speed to float32 rounding, for one instance and for a batch."""
    rng = np.random.default_rng(3)
    for shape in [(17, 3), (1, 1000, 3), (4, 250, 3)]:
        x = rng.normal(size=shape).astype(np.float32)
        lo, hi = col.point_bounds(x)
        np.testing.assert_array_equal(lo, x.min(axis=-2))
        np.testing.assert_array_equal(hi, x.max(axis=-2))
        assert lo.dtype == np.float64 and lo.shape == shape[:-2] + (3,)
        want = float(np.sqrt(np.max(np.sum(x.astype(np.float64) ** 2, axis=-1))))
        assert abs(col.max_speed(x) - want) <= 1e-6 * want
    assert col.max_speed(np.zeros((0, 3), np.float32)) == 0.0


def test_chained_launches_only_where_the_kernels_wait():
    """chain_launches is a CUDA graph setting: resolved off on the CPU, and the CPU build of
    the substep kernels holds no griddepcontrol instruction (launch_chain.chain_compiled), so
    no solver there looks for programmatic edges. The chained kernels run on the CPU as before
    (every other test here)."""
    from solver.mpm import launch_chain
    from solver.mpm.solver import CHAINED_KERNELS
    assert SolverConfig(chain_launches=True).resolved(cuda=False).chain_launches is False
    assert SolverConfig(chain_launches=True).resolved(cuda=True).chain_launches is True
    assert SolverConfig().resolved(cuda=True).chain_launches is True  # the CUDA default
    assert SolverConfig().resolved(cuda=False).chain_launches is False
    assert not launch_chain.chain_compiled("cpu")
    sv, sf = icosphere(1, 0.08)
    v, f = sheet(4, 4, 0.2, 0.2, 0.1)
    solver = MPMSolver(build_model(v, f, CLOTH, body_faces=sf), 0.05, SolverConfig(chain_launches=True))
    assert solver._chain_keys is None and solver.chained_edges == 0
    # the symbol names the driver reports map back to these kernels' Warp keys
    keys = {kern.key for kern in CHAINED_KERNELS}
    assert launch_chain._warp_key("p2g_particles_7f7f9cac_cuda_kernel_forward") in keys
    assert launch_chain._warp_key("p2g_particles_7f7f9cac_cuda_kernel_backward") is None
    assert launch_chain._warp_key("penetration_depth_86f5fe86_cuda_kernel_forward") not in keys


def _moving_body_drop(n_frames=7, materials=CLOTH, **config):
    """A sheet dropped onto a sphere that rises and slides under it (0.1 m/s up, 0.25 m/s
    sideways); the grid settings of the CUDA default (no in-frame checks, a roomy first box)."""
    sv, sf = icosphere(2, 0.08)
    frames = np.stack([sv + [0.01 * n, 0.004 * n, 0.0] for n in range(n_frames)])
    v, f = sheet(9, 9, 0.2, 0.2, 0.1)
    cfg = SolverConfig(check_every=0, margin_cells=6, first_box_headroom=1.6, growth_factor=1.3, **config)
    return simulate_garment(v, f, None, sf, frames, 25.0, materials, 0.025, 10, config=cfg)


@pytest.mark.parametrize("materials", [CLOTH, [CLOTH, CLOTH.replace(isotropic=True)]], ids=["one", "batch"])
def test_pipelined_frames_give_the_plain_loops_results(materials):
    """pipeline_frames: each frame is set up from bounds on the last one's result before that
    result is read; where the bounds hold, that only selects samples that splat nothing, so the
    motion is bitwise the plain loop's (one garment, and a batch of two as the fit runs)."""
    plain = _moving_body_drop(materials=materials)  # the CPU default: no pipelining
    piped = _moving_body_drop(materials=materials, pipeline_frames=True)
    assert plain.success.all() and piped.success.all()
    assert np.abs(plain.positions[:, -1] - plain.positions[:, 0]).max() > 0.01  # the sheet moved
    assert plain.timing["frames_ahead"] == plain.timing["ahead_misses"] == 0
    # frames 1-5 are set up ahead (the last, 6, has no frame after it), most of them kept
    assert piped.timing["frames_ahead"] >= 3
    assert piped.timing["frames_ahead"] + piped.timing["ahead_misses"] == len(plain.substeps) - 1
    np.testing.assert_array_equal(plain.positions, piped.positions)
    np.testing.assert_array_equal(plain.velocities, piped.velocities)
    np.testing.assert_array_equal(plain.final_d3, piped.final_d3)
    np.testing.assert_array_equal(plain.substeps, piped.substeps)
    np.testing.assert_array_equal(plain.max_depth, piped.max_depth)
    # the looser bounds select more samples, never fewer
    assert all(p >= q for p, q in zip(piped.timing["collider_samples_splatted"], plain.timing["collider_samples_splatted"]))


def test_pipelined_frames_whose_bounds_fail_are_run_again(monkeypatch):
    """With no speed margin the bound fails as soon as the sheet moves: each frame set up ahead
    is dropped and run again from its start on the exact values, with the same results."""
    from solver.mpm import simulate as sim

    plain = _moving_body_drop()
    monkeypatch.setattr(sim, "AHEAD_SPEED_MARGIN", 0.0)
    missed = _moving_body_drop(pipeline_frames=True)
    assert missed.timing["ahead_misses"] == len(plain.substeps) - 1 and missed.timing["frames_ahead"] == 0
    np.testing.assert_array_equal(plain.positions, missed.positions)
    np.testing.assert_array_equal(plain.final_d3, missed.final_d3)
    assert missed.success.all()
