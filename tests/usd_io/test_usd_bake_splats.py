"""Issue 4: time-sampled splats in a bake (stages/bake.py `bake_motion`, the code the bake stage
runs). Fitted Gaussians bound to a skinned cylinder and a grid garment are baked on a motion;
at every frame the splats in the shot must be the binding (GaussianAvatars: position =
k R_f t + c_f, scale = k exp(s), rotation = q_f (x) q) applied to the mesh at that frame.

The expectation is computed here in numpy from the formula, from what the composed shot
itself says (the binding primvars the asset carries and the mesh the cache moves; UsdSkel's
own skinning for the body), never by calling the binding code under test.
"""
from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdSkel, UsdVol

import usd_io
from usd_io import layout
from usd_test_data import FPS, PROVENANCE, assert_no_validation_errors, linear_blend_skinning, world_from_local

FRAMES = 9
START = 2001


def quaternion_matrices(wxyz: np.ndarray) -> np.ndarray:
    """(N,4) (w, x, y, z) -> (N,3,3) rotation matrices (normalised first)."""
    q = np.asarray(wxyz, np.float64)
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def expected_binding(vertices, faces, face_ids, offsets, local_rotations, local_log_scales):
    """(positions, rotation matrices, scales) of Gaussians bound to `faces` of `vertices`."""
    v = np.asarray(vertices, np.float64)
    tri = np.asarray(faces, np.int64)[np.asarray(face_ids, np.int64)]
    v0, v1, v2 = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
    edge = v1 - v0
    normal = np.cross(edge, v2 - v0)
    edge_length, doubled_area = np.linalg.norm(edge, axis=1), np.linalg.norm(normal, axis=1)
    e, n = edge / edge_length[:, None], normal / doubled_area[:, None]
    frame = np.stack([e, np.cross(n, e), n], axis=-1)  # columns: tangent, bitangent, normal
    k = 0.5 * (edge_length + doubled_area / edge_length)
    centroid = (v0 + v1 + v2) / 3.0
    positions = k[:, None] * np.einsum("nij,nj->ni", frame, np.asarray(offsets, np.float64)) + centroid
    rotations = frame @ quaternion_matrices(local_rotations)
    scales = k[:, None] * np.exp(np.asarray(local_log_scales, np.float64))
    return positions, rotations, scales


def bend_motion(cylinder_rig) -> np.ndarray:
    local = np.repeat(cylinder_rig["joint_local_transforms"][:1], FRAMES, axis=0).copy()
    for frame in range(FRAMES):
        c, s = np.cos(0.12 * frame), np.sin(0.12 * frame)
        local[frame, 1, :3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        local[frame, 0, :3, 3] = [0.02 * frame, 0.0, -0.01 * frame]
    return local


def flutter(rest: np.ndarray) -> np.ndarray:
    t = np.arange(FRAMES, dtype=np.float64)[:, None]
    offset = np.stack([0.03 * np.sin(6 * rest[:, 1] + 0.7 * t), 0.02 * np.cos(5 * rest[:, 0] - 0.4 * t),
                       0.04 * np.sin(4 * rest[:, 0] + t)], axis=-1)
    return (rest[None] + offset).astype(np.float32)


def appearance_from_asset(asset_path, body_faces: int, body_vertices: int, seed: int = 0):
    """An AppearanceModel whose Gaussians are the asset's (same binding parameters), body and
    garment rows interleaved at random with each set's order kept (as a fit leaves them)."""
    from solver.gaussians.train import AppearanceModel

    splats = usd_io.read_gaussians(asset_path)
    body, garment = splats["body"], splats["garment"]
    order = np.random.default_rng(seed).permutation(np.r_[np.zeros(body.count, bool), np.ones(garment.count, bool)])
    rows = {"body": iter(range(body.count)), "garment": iter(range(garment.count))}
    params = {k: [] for k in ("face_ids", "offsets", "log_scales", "quats")}
    for is_garment in order:
        name, source, base = ("garment", garment, body_faces) if is_garment else ("body", body, 0)
        i = next(rows[name])
        params["face_ids"].append(source.parent_face_index[i] + base)
        params["offsets"].append(source.local_offsets[i])
        params["log_scales"].append(source.local_log_scales[i])
        params["quats"].append(source.local_rotations[i])
    params = {k: np.asarray(v, np.int32 if k == "face_ids" else np.float32) for k, v in params.items()}
    count = len(order)
    params.update(opacity_logits=np.zeros(count, np.float32), sh=np.zeros((count, 1, 3), np.float32))
    model = AppearanceModel(params, None, np.eye(3)[None], np.zeros((1, 3)))
    arrays = {"num_body_vertices": np.int64(body_vertices), "num_body_faces": np.int64(body_faces)}
    return model, arrays


def simulated(cylinder_rig, grid_garment):
    """What simulate/<motion>/garment.npz holds, for a rig body: LBS body + fluttering garment."""
    local = bend_motion(cylinder_rig)
    world = world_from_local(local, cylinder_rig["parents"])
    body = np.stack([linear_blend_skinning(cylinder_rig["rest_vertices"], cylinder_rig["skin_indices"],
                                           cylinder_rig["skin_weights"], world[f], cylinder_rig["bind_transforms"])
                     for f in range(FRAMES)]).astype(np.float32)
    points = flutter(grid_garment["rest_points"])
    return {"positions": points, "velocities": np.gradient(points, 1.0 / FPS, axis=0).astype(np.float32),
            "body_vertices": body, "local_transforms": local, "frame_start": np.int64(START), "fps": np.float64(FPS)}


def capture(cylinder_rig, grid_garment):
    return {"body_faces": cylinder_rig["faces"], "garment_faces": grid_garment["faces"],
            "garment_frames": grid_garment["rest_points"][None]}


@pytest.fixture(scope="module")
def splat_bake(built_asset, cylinder_rig, grid_garment):
    from stages.bake import bake_motion

    sim = simulated(cylinder_rig, grid_garment)
    appearance = appearance_from_asset(built_asset["asset"], len(cylinder_rig["faces"]), len(cylinder_rig["rest_vertices"]))
    summary = bake_motion(built_asset["folder"] / "bake" / "bend", asset_path=built_asset["asset"],
                          cap=capture(cylinder_rig, grid_garment), sim=sim, appearance=appearance,
                          provenance=dict(PROVENANCE, motion="bend"))
    return dict(summary, sim=sim, stage=Usd.Stage.Open(str(summary["shot"])))


def splat_field(stage, name) -> UsdVol.ParticleField3DGaussianSplat:
    return UsdVol.ParticleField3DGaussianSplat(stage.GetPrimAtPath(layout.SPLAT_PRIM[name]))


def baked_at(field, time):
    positions = np.asarray(field.GetPositionsAttr().Get(time), np.float64)
    rotations = quaternion_matrices(usd_io._vt.quatf_to_numpy(field.GetOrientationsAttr().Get(time)))
    return positions, rotations, np.asarray(field.GetScalesAttr().Get(time), np.float64)


def binding_of(field):
    primvars = UsdGeom.PrimvarsAPI(field.GetPrim())
    get = lambda name: primvars.GetPrimvar(name).Get()  # noqa: E731
    return (np.asarray(get("binding:parentFaceIndex")), np.asarray(get("binding:localOffset")),
            usd_io._vt.quatf_to_numpy(get("binding:localRotation")), np.asarray(get("binding:localLogScale")))


def assert_bound(field, time, vertices, faces, label):
    expected = expected_binding(vertices, faces, *binding_of(field))
    for what, seen, want, atol in zip(("positions", "orientations", "scales"), baked_at(field, time), expected, (2e-6, 2e-5, 1e-7)):
        np.testing.assert_allclose(seen, want, rtol=1e-5, atol=atol, err_msg=f"{label} {what} at {time}")


def test_splats_are_time_sampled_over_the_shot(splat_bake):
    assert splat_bake["splats"] == {"body": 30, "garment": 20}
    times = list(START + np.arange(FRAMES, dtype=np.float64))
    for name in ("body", "garment"):
        field = splat_field(splat_bake["stage"], name)
        for attribute in (field.GetPositionsAttr(), field.GetOrientationsAttr(), field.GetScalesAttr(), field.GetExtentAttr()):
            assert attribute.GetTimeSamples() == times, attribute.GetPath()


def test_garment_splats_follow_the_simulated_garment(splat_bake, grid_garment):
    """Frame k: the binding on the garment mesh the shot shows at k (= the simulated frame k)."""
    stage = splat_bake["stage"]
    field = splat_field(stage, "garment")
    mesh_points = UsdGeom.Mesh(stage.GetPrimAtPath(layout.GARMENT)).GetPointsAttr()
    faces = usd_io.read_garment(stage).faces
    for k in range(FRAMES):
        time = START + k
        shown = np.asarray(mesh_points.Get(time), np.float64)
        np.testing.assert_array_equal(shown, splat_bake["sim"]["positions"][k])
        assert_bound(field, time, shown, faces, "garment")
    # The splats really move with the garment (a static bake would fail the loop above too).
    first, last = (baked_at(field, START + k)[0] for k in (0, FRAMES - 1))
    assert np.abs(last - first).max() > 0.02


def test_body_splats_follow_the_posed_body(splat_bake, cylinder_rig):
    """Frame k: the binding on the body as UsdSkel skins it in the shot at k."""
    stage = splat_bake["stage"]
    field = splat_field(stage, "body")
    skel_cache = UsdSkel.Cache()
    skel_cache.Populate(UsdSkel.Root(stage.GetPrimAtPath(layout.BODY)), Usd.TraverseInstanceProxies())
    skel_query = skel_cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(layout.SKELETON)))
    skinning = skel_cache.GetSkinningQuery(stage.GetPrimAtPath(layout.BODY_MESH))
    rest = UsdGeom.Mesh(stage.GetPrimAtPath(layout.BODY_MESH)).GetPointsAttr()
    for k in range(FRAMES):
        time = Usd.TimeCode(START + k)
        points = rest.Get(time)
        assert skinning.ComputeSkinnedPoints(skel_query.ComputeSkinningTransforms(time), points, time)
        skinned = np.asarray(points, np.float64)
        np.testing.assert_allclose(skinned, splat_bake["sim"]["body_vertices"][k], atol=1e-5)
        assert_bound(field, time.GetValue(), skinned, cylinder_rig["faces"], "body")
    first, last = (baked_at(field, START + k)[0] for k in (0, FRAMES - 1))
    assert np.abs(last - first).max() > 0.05


def test_splat_extent_contains_every_gaussian(splat_bake):
    for name in ("body", "garment"):
        field = splat_field(splat_bake["stage"], name)
        for k in (0, FRAMES // 2, FRAMES - 1):
            positions, _, scales = baked_at(field, START + k)
            low, high = np.asarray(field.GetExtentAttr().Get(START + k), np.float64)
            reach = 3 * scales.max(axis=1, keepdims=True)
            assert (positions - reach >= low - 1e-6).all() and (positions + reach <= high + 1e-6).all(), (name, k)


def test_splat_bake_layers_validate(splat_bake):
    assert_no_validation_errors(splat_bake["cache"])
    assert_no_validation_errors(splat_bake["shot"], shot_range=splat_bake["shot_range"])


def test_read_baked_splats_returns_the_samples(splat_bake):
    baked = usd_io.read_baked_splats(splat_bake["shot"])
    assert sorted(baked) == ["body", "garment"]
    times, frames = baked["garment"]
    np.testing.assert_array_equal(times, START + np.arange(FRAMES))
    field = splat_field(splat_bake["stage"], "garment")
    np.testing.assert_array_equal(frames.positions[4], np.asarray(field.GetPositionsAttr().Get(START + 4)))
    assert frames.orientations.shape == (FRAMES, 20, 4) and frames.scales.shape == (FRAMES, 20, 3)


def test_bake_without_appearance_has_no_splat_samples(built_asset, cylinder_rig, grid_garment):
    from stages.bake import bake_motion

    summary = bake_motion(built_asset["folder"] / "bake" / "plain", asset_path=built_asset["asset"],
                          cap=capture(cylinder_rig, grid_garment), sim=simulated(cylinder_rig, grid_garment))
    stage = Usd.Stage.Open(str(summary["shot"]))
    assert summary["splats"] == {}
    assert splat_field(stage, "garment").GetPositionsAttr().GetNumTimeSamples() == 0
    assert UsdGeom.Mesh(stage.GetPrimAtPath(layout.GARMENT)).GetPointsAttr().GetNumTimeSamples() == FRAMES
    assert_no_validation_errors(summary["shot"])


def test_bake_refuses_a_motion_of_other_meshes(built_asset, cylinder_rig, grid_garment, tmp_path):
    from pipeline.stage import StageError
    from stages.bake import bake_motion

    sim = simulated(cylinder_rig, grid_garment)
    sim["body_vertices"] = sim["body_vertices"][:, :-1]
    appearance = appearance_from_asset(built_asset["asset"], len(cylinder_rig["faces"]), len(cylinder_rig["rest_vertices"]))
    with pytest.raises(StageError, match="vertex counts"):
        bake_motion(tmp_path / "bad", asset_path=built_asset["asset"], cap=capture(cylinder_rig, grid_garment),
                    sim=sim, appearance=appearance)
    assert not (tmp_path / "bad" / "cache.usdc").exists()


def test_bake_stage_needs_the_fit_only_for_splats():
    from pipeline.stage import StageOutput
    from stages.bake import Bake, BakeParams

    assert Bake.needs(BakeParams(), None, {"name": "m"})["fit"] == StageOutput("fit_appearance", optional=True)
    assert "fit" not in Bake.needs(BakeParams(splats=False), None, {"name": "m"})
    assert Bake.version >= 2
