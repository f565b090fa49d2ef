"""The grid follows the garment and its cost follows the garment, not the scene; body driving."""

import numpy as np

from solver.mpm import SolverConfig, scale_rest_shape, simulate_garment
from solver.skinning import frame_velocities, interpolate_frames, skin_vertices
from solver_scenes import CLOTH, icosphere, pin_to_triangle, sheet, static_frames, vertical_strip

CFG = SolverConfig(margin_cells=4)


def test_grid_follows_falling_garment():
    v, f = sheet(7, 7, 0.12, 0.12, 0.0)
    r = simulate_garment(v, f, None, np.zeros((0, 3), int), np.zeros((26, 0, 3)), 25.0, CLOTH, 0.02, 10, config=CFG)
    drop = -r.positions[0, -1, :, 1].mean()
    assert drop > 4.5  # ~ g t^2 / 2 = 4.9 m in 1 s
    # a fixed box would need > drop / dx = 225 cells along Y; the moving box stays small
    assert max(r.timing["grid_dims"]) < 40
    assert r.success.all() and all(w == "" for w in r.warnings[0])


def test_cost_follows_garment_not_scene_extent():
    sv, sf = icosphere(2, 0.08)
    far_v, far_f = icosphere(2, 0.5, center=(20.0, 0.0, 0.0))  # a scene 40x larger: far collider
    both_v = np.concatenate([sv, far_v])
    both_f = np.concatenate([sf, far_f + len(sv)])
    v, f = sheet(9, 9, 0.2, 0.2, 0.1)
    small = simulate_garment(v, f, None, sf, static_frames(sv, 4), 25.0, CLOTH, 0.025, 10, config=CFG)
    large = simulate_garment(v, f, None, both_f, static_frames(both_v, 4), 25.0, CLOTH, 0.025, 10, config=CFG)
    assert large.timing["grid_bytes"] == small.timing["grid_bytes"]
    assert max(large.timing["body_faces_used"]) <= small.timing["body_faces_total"]  # far faces culled
    assert np.allclose(large.positions, small.positions, atol=1e-6)
    # twice the garment resolution: particle memory grows, grid memory is fixed by the box
    v2, f2 = sheet(17, 17, 0.2, 0.2, 0.1)
    fine = simulate_garment(v2, f2, None, sf, static_frames(sv, 2), 25.0, CLOTH, 0.025, 10, config=CFG)
    assert fine.timing["particle_bytes"] > 3.5 * small.timing["particle_bytes"]
    assert fine.timing["grid_bytes"] <= 1.1 * small.timing["grid_bytes"]


def test_attached_vertices_ride_a_moving_body():
    tri = np.array([[-0.5, 0.99, 0.0], [0.5, 0.99, 0.0], [0.0, 1.5, 0.0]])
    v, f = vertical_strip(5, 9, 0.08, 0.16, 1.0)
    att = pin_to_triangle(v, np.arange(5), tri)
    n = 26
    shift = np.linspace(0.0, 0.2, n)[:, None, None] * np.array([1.0, 0.0, 0.0])  # 0.2 m/s along X
    frames = static_frames(tri, n) + shift
    r = simulate_garment(v, f, att, np.array([[0, 1, 2]]), frames, 25.0, CLOTH, 0.02, 10, config=CFG, check_depth=False)
    expect = v[None, :5] + shift  # the pinned row moves exactly with the body
    assert np.allclose(r.positions[0, :, :5], expect, atol=1e-5)
    assert np.allclose(r.velocities[0, 1:, :5, 0], 0.2, atol=1e-5)
    # the free part is dragged along (the whole strip translated by ~0.2 m)
    assert abs(r.positions[0, -1, 5:, 0].mean() - 0.2) < 0.05
    assert r.success.all()


def test_rest_shape_alpha_scales_y_about_attachment():
    v, _ = vertical_strip(3, 5, 0.1, 0.4, 1.0)
    ids = np.arange(3)  # top row at y = 1
    r = scale_rest_shape(v, ids, 0.9)
    assert np.allclose(r[:, [0, 2]], v[:, [0, 2]])
    assert np.allclose(r[:, 1], 1.0 + 0.9 * (v[:, 1] - 1.0))


def test_alpha_below_one_shortens_the_hang():
    tri = np.array([[-0.5, 0.99, 0.0], [0.5, 0.99, 0.0], [0.0, 1.5, 0.0]])
    v, f = vertical_strip(5, 11, 0.08, 0.2, 1.0)
    att = pin_to_triangle(v, np.arange(5), tri)
    mats = [CLOTH.replace(youngs_modulus=2e4), CLOTH.replace(youngs_modulus=2e4, rest_shape_alpha=0.9)]
    r = simulate_garment(v, f, att, np.array([[0, 1, 2]]), static_frames(tri, 21), 25.0, mats, 0.02, 10,
                         config=SolverConfig(margin_cells=4, damping=10.0), check_depth=False)
    bottom = r.positions[:, -1, -5:, 1].mean(-1)
    assert bottom[1] > bottom[0] + 0.01  # the shorter rest shape pulls the hem up


def test_lbs_matches_numpy():
    rng = np.random.default_rng(0)
    rest = rng.standard_normal((50, 3))
    idx = rng.integers(0, 4, (50, 2))
    w = rng.random((50, 2))
    w /= w.sum(1, keepdims=True)
    mats = np.tile(np.eye(4), (4, 1, 1))
    for j in range(4):
        a = rng.standard_normal() * 0.5
        mats[j, :3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
        mats[j, :3, 3] = rng.standard_normal(3)
    got = skin_vertices(rest, idx, w, mats)
    hom = np.concatenate([rest, np.ones((50, 1))], 1)
    expect = sum(w[:, k, None] * np.einsum("vij,vj->vi", mats[idx[:, k]], hom)[:, :3] for k in range(2))
    assert np.allclose(got, expect, atol=1e-5)


def test_frame_interpolation_and_velocity():
    frames = np.stack([np.zeros((3, 3)), np.ones((3, 3)), 3 * np.ones((3, 3))])
    x, vel = interpolate_frames(frames, t=0.25 / 25.0, fps=25.0)
    assert np.allclose(x, 0.25) and np.allclose(vel, 25.0)
    x, vel = interpolate_frames(frames, t=1.5 / 25.0, fps=25.0)
    assert np.allclose(x, 2.0) and np.allclose(vel, 50.0)
    assert np.allclose(frame_velocities(frames, 25.0)[1], 50.0)


def test_dense_cube_mode_matches_moving_box():
    """The reference layout (fixed cube) gives the same motion at a far larger grid cost."""
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(9, 9, 0.2, 0.2, 0.1)
    frames = static_frames(sv, 6)
    box = simulate_garment(v, f, None, sf, frames, 25.0, CLOTH, 0.025, 10, config=CFG)
    cube = simulate_garment(v, f, None, sf, frames, 25.0, CLOTH, 0.025, 10,
                            config=SolverConfig(dense_box=((-0.4, -0.4, -0.4), (0.4, 0.4, 0.4))))
    assert cube.timing["grid_dims"] == [33, 33, 33]
    assert cube.timing["grid_bytes"] > 1.5 * box.timing["grid_bytes"]
    assert np.allclose(cube.positions, box.positions, atol=1e-4)


def _parting_sheets(monkeypatch, margin, retries=None, dense_box=None, ahead_margin=None, far_body=False, **config):
    """Two small sheets of one garment flying apart at 3 m/s each (falling too), with the
    frame-start growth estimate forced to zero: a margin of 2 cells cannot hold one frame's
    spread (24 cm, about 10 cells)."""
    from solver.mpm import simulate as sim

    monkeypatch.setattr(sim, "spread_speed", lambda v, near_body: 0.0)
    if retries is not None:
        monkeypatch.setattr(sim, "MAX_FRAME_RETRIES", retries)
    if ahead_margin is not None:
        monkeypatch.setattr(sim, "AHEAD_SPEED_MARGIN", ahead_margin)
    a, f = sheet(4, 4, 0.06, 0.06, 0.0)
    v = np.concatenate([a - [0.05, 0.0, 0.0], a + [0.05, 0.0, 0.0]])
    faces = np.concatenate([f, f + len(a)])
    vel = np.zeros_like(v)
    vel[: len(a), 0], vel[len(a):, 0] = -3.0, 3.0
    cfg = SolverConfig(margin_cells=margin, check_every=0, dense_box=dense_box, **config)
    body_faces, body_frames = np.zeros((0, 3), int), np.zeros((3, 0, 3))
    if far_body:  # a collider 3 m below, which no sample of reaches (the pipelined loop needs one)
        sv, body_faces = icosphere(1, 0.1, (0.0, -3.0, 0.0))
        body_frames = static_frames(sv, 3)
    r = simulate_garment(v, faces, None, body_faces, body_frames, 25.0, CLOTH, 0.025, 10, config=cfg,
                         initial_velocities=vel)
    monkeypatch.undo()
    return r


def test_a_frame_that_outgrows_its_grid_is_run_again_on_a_larger_one(monkeypatch):
    """check_every=0 (no host check inside a frame): a frame whose garment reached the grid's
    edge is run again from its start on a grown grid, and its result is the one a grid that was
    large enough from the start gives (same nodes on the dx lattice, so the same sums)."""
    lost = _parting_sheets(monkeypatch, margin=2, retries=0)
    assert any("grid border" in w for w in lost.warnings[0])  # the scene does outgrow its grid
    again = _parting_sheets(monkeypatch, margin=2)
    assert sum(again.timing["frame_retries"]) >= 1
    assert all(w == "" for w in again.warnings[0])
    roomy = _parting_sheets(monkeypatch, margin=12)
    assert sum(roomy.timing["frame_retries"]) == 0 and all(w == "" for w in roomy.warnings[0])
    assert again.success.all() and roomy.success.all()
    np.testing.assert_allclose(again.positions, roomy.positions, atol=1e-6)
    assert np.abs(lost.positions - roomy.positions).max() > 1e-4  # what the re-run saved
    # a fixed grid cannot grow: no re-run (it would repeat the frame), the warning stays
    fixed = _parting_sheets(monkeypatch, margin=2, dense_box=((-0.15, -0.3, -0.1), (0.15, 0.1, 0.1)))
    assert sum(fixed.timing["frame_retries"]) == 0 and any("grid border" in w for w in fixed.warnings[0])


def test_a_frame_that_outgrows_its_grid_is_run_again_while_the_next_one_is_queued(monkeypatch):
    """pipeline_frames with no speed margin: the frame after is queued on the device (set up for
    a garment that does not spread) before the host sees that this one reached the grid's edge;
    the re-run drops it, and every result is the plain loop's."""
    plain = _parting_sheets(monkeypatch, margin=2, far_body=True)
    piped = _parting_sheets(monkeypatch, margin=2, ahead_margin=0.0, far_body=True, pipeline_frames=True)
    assert sum(piped.timing["frame_retries"]) >= 1 and piped.timing["ahead_misses"] >= 1
    assert piped.timing["frame_retries"] == plain.timing["frame_retries"]
    np.testing.assert_array_equal(plain.positions, piped.positions)
    assert all(w == "" for w in piped.warnings[0])


def test_a_grid_spacing_far_below_the_scene_is_refused_by_name():
    """dx 0.1 mm around a 40 cm sheet: over 10^9 nodes. The solver refuses before allocating
    anything, with the node count, the memory and the box; the pipeline reports it as a bad
    setting (exit 2)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fitting"))
    from sway_scene import sway_scene

    import pytest

    from pipeline.stage import is_input_error
    from solver.mpm import GarmentMaterial, GridTooLarge, simulate_garment

    rest, faces, att, bar_faces, body, fps = sway_scene(n=4, frames=2)
    with pytest.raises(GridTooLarge, match=r"grid too large: .* nodes \(.* GB\) .* at dx 0.0001 m") as info:
        simulate_garment(rest, faces, att, bar_faces, body, fps, [GarmentMaterial()], dx=1e-4, substeps=2)
    assert is_input_error(info.value)
