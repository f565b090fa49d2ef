"""Newton VBD ground truth for the synthetic capture: physical facts at a tiny size (CPU)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from synth_scenes import cone_skirt, skirt_on_sphere, uv_sphere

newton = pytest.importorskip("newton", reason="newton (the [synth] extra) is not installed")

from stages.capture.groundtruth_newton import (  # noqa: E402
    DEFAULT_MATERIAL,
    GroundTruthResult,
    resolve_material,
    simulate_ground_truth,
)

SUBSTEPS = 20


@pytest.fixture(scope="module")
def skirt_run():
    sc = skirt_on_sphere(n_frames=10, fps=25.0, speed=0.5)
    calls = []
    res = simulate_ground_truth(
        sc["body_frames"], sc["body_faces"], sc["garment_rest"], sc["garment_faces"],
        sc["attach_vertex_ids"], sc["attach_body_tri"], sc["attach_bary"], sc["fps"],
        material={"friction": 0.4}, substeps=SUBSTEPS, device="cpu",
        progress=lambda done, total: calls.append((done, total)),
    )
    return sc, res, calls


def test_output_shape_finite_and_progress(skirt_run):
    sc, res, calls = skirt_run
    assert isinstance(res, GroundTruthResult)
    n, v = sc["body_frames"].shape[0], sc["garment_rest"].shape[0]
    assert res.positions.shape == (n, v, 3) and res.positions.dtype == np.float32
    assert np.asarray(res).shape == (n, v, 3)
    assert np.all(np.isfinite(res.positions))
    assert calls[-1] == (n, n) and len(calls) == n
    np.testing.assert_allclose(res.positions[0], sc["garment_rest"], atol=1e-6)


def test_attached_vertices_follow_body_exactly(skirt_run):
    sc, res, _ = skirt_run
    ids = sc["attach_vertex_ids"]
    tris = sc["body_faces"][sc["attach_body_tri"]]
    target = np.einsum("ak,fakd->fad", sc["attach_bary"], sc["body_frames"][:, tris])
    np.testing.assert_allclose(res.positions[:, ids], target, atol=1e-5)
    # and they really moved with the body (0.5 m/s sideways)
    assert res.positions[-1, ids, 0].mean() - res.positions[0, ids, 0].mean() == pytest.approx(
        0.5 * 9 / 25.0, rel=1e-3)


def test_free_part_falls_and_drapes(skirt_run):
    sc, res, _ = skirt_run
    free = np.setdiff1d(np.arange(sc["garment_rest"].shape[0]), sc["attach_vertex_ids"])
    y = res.positions[:, free, 1].mean(axis=1)
    assert y[-1] < y[0] - 0.03, y  # the brim drops under gravity onto the sphere
    assert np.all(np.diff(y[:5]) < 0)
    # no edge stretched beyond 3x its rest length (the project's success criterion)
    f = sc["garment_faces"]
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    rest = np.linalg.norm(sc["garment_rest"][e[:, 0]] - sc["garment_rest"][e[:, 1]], axis=1)
    cur = np.linalg.norm(res.positions[:, e[:, 0]] - res.positions[:, e[:, 1]], axis=2)
    assert (cur / rest).max() < 3.0


def test_no_penetration_into_moving_body(skirt_run):
    sc, res, _ = skirt_run
    r = sc["sphere_radius"]
    d = np.linalg.norm(res.positions - sc["sphere_center"][:, None, :], axis=2)
    # the UV sphere's flat facets sit up to ~2.5 mm inside the ideal sphere; allow 5 mm total
    assert d.min() > r - 5e-3, d.min()


def test_material_and_solver_recorded(skirt_run):
    _, res, _ = skirt_run
    assert res.material["friction"] == 0.4
    assert set(res.material) == set(DEFAULT_MATERIAL)
    rec = res.record()
    json.dumps(rec)
    assert rec["simulator"] == "newton.solvers.SolverVBD"
    assert rec["solver"]["substeps"] == SUBSTEPS and rec["solver"]["up_axis"] == "Y"
    assert res.timings["per_frame_s"] > 0


def _free_disc():
    # an almost flat annulus/disc of cloth 1 m up, body far away, nothing attached
    gv, gf, _ = cone_skirt(0.02, 0.2, 1.0, 1.0, n_rings=5, n_around=16)
    bv, bf, _ = uv_sphere(0.1, (3.0, 0.0, 0.0), n_lat=4, n_lon=6)
    frames = np.repeat(bv[None], 6, axis=0)
    empty = np.zeros((0,), dtype=np.int64)
    return frames, bf, gv, gf, empty, empty, np.zeros((0, 3))


def test_unattached_garment_free_falls_deterministically():
    frames, bf, gv, gf, ids, tri, bary = _free_disc()
    fps = 25.0
    ra = simulate_ground_truth(frames, bf, gv, gf, ids, tri, bary, fps, substeps=10)
    a = ra.positions
    # the far-away body was culled (nothing of it within body_cull_distance of the garment)
    assert ra.solver["body_faces_simulated"] == 0 and ra.solver["body_faces_input"] == len(bf)
    assert ra.solver["frames_near_speed_cap"] == []  # max_speed widened the contact gap enough
    drop = a[0, :, 1].mean() - a[:, :, 1].mean(axis=1)
    t = np.arange(len(a)) / fps
    expected = 0.5 * 9.81 * t**2
    # implicit Euler lags the analytic parabola by ~g t dt; 10 % is plenty at 10 substeps
    np.testing.assert_allclose(drop[1:], expected[1:], rtol=0.1)
    # a rigid fall: the shape in x/z does not change
    np.testing.assert_allclose(a[-1][:, [0, 2]], a[0][:, [0, 2]], atol=1e-3)
    b = simulate_ground_truth(frames, bf, gv, gf, ids, tri, bary, fps, substeps=10).positions
    np.testing.assert_array_equal(a, b)


def test_bad_inputs_are_rejected_before_simulating():
    frames, bf, gv, gf, ids, tri, bary = _free_disc()
    with pytest.raises(ValueError, match="unknown garment material key"):
        resolve_material({"stiffnes": 1.0})
    bad = gv.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="garment_rest contains NaN"):
        simulate_ground_truth(frames, bf, bad, gf, ids, tri, bary, 25.0)
    with pytest.raises(ValueError, match="attach_vertex_ids out of range"):
        simulate_ground_truth(frames, bf, gv, gf, [10_000], [0], [[1, 0, 0]], 25.0)
    with pytest.raises(ValueError, match="body_faces index out of range"):
        simulate_ground_truth(frames, bf + 1000, gv, gf, ids, tri, bary, 25.0)


def test_settle_frames_drape_before_frame_zero():
    frames, bf, gv, gf, ids, tri, bary = _free_disc()
    r = simulate_ground_truth(frames[:2], bf, gv, gf, ids, tri, bary, 25.0, substeps=5, settle_frames=2)
    assert r.solver["settle_frames"] == 2 and r.timings["frames_simulated"] == 3
    # two frames (0.08 s) of free fall happened before frame 0 was recorded
    assert gv[:, 1].mean() - r.positions[0, :, 1].mean() > 0.8 * 0.5 * 9.81 * 0.08**2


def test_body_inside_the_flare_is_kept_for_contact():
    # Legs inside a flared skirt are far from every cloth vertex but inside the cloth's box: the
    # cull must keep them (dropping them let the first generated capture's hem sink into the legs).
    from stages.capture.groundtruth_newton import _cull_body

    gv, gf, _ = cone_skirt(0.1, 0.45, 1.0, 0.5, n_rings=5, n_around=16)
    leg, leg_f, _ = uv_sphere(0.05, (0.0, 0.6, 0.0), n_lat=4, n_lon=6)
    far, far_f, _ = uv_sphere(0.05, (3.0, 0.6, 0.0), n_lat=4, n_lon=6)
    bv = np.concatenate([leg, far])
    bf = np.concatenate([leg_f, far_f + len(leg)])
    from scipy.spatial import cKDTree

    assert cKDTree(gv).query(leg)[0].min() > 0.15  # every leg vertex is > 15 cm from the cloth
    frames, faces, _ = _cull_body(bv[None], bf, gv, np.zeros(0, np.int64), 0.15)
    assert len(faces) == len(leg_f)  # the leg stays, the far sphere goes
    np.testing.assert_allclose(np.sort(frames[0], axis=0), np.sort(leg, axis=0))
