"""asset.usda composition and bakes: cache.usdc + shot.usda over the asset."""
from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdSkel, UsdVol

import usd_io
from usd_io import layout
from usd_test_data import FPS, PROVENANCE, assert_no_validation_errors, linear_blend_skinning, rotation_z, world_from_local

FRAMES = 12
START = 1001.0


def garment_motion(rest: np.ndarray) -> np.ndarray:
    t = np.arange(FRAMES, dtype=np.float32)[:, None, None]
    sway = np.zeros((FRAMES, 1, 3), np.float32)
    sway[..., 0] = 0.02 * np.sin(t[..., 0] * 0.5)
    return rest[None] + sway * (0.9 - rest[None, :, 1:2]) * 4  # lower vertices swing more


def splat_motion(count: int) -> usd_io.SplatFrames:
    rng = np.random.default_rng(7)
    base = rng.uniform(-0.3, 0.3, (count, 3)).astype(np.float32)
    quaternion = np.array([np.cos(0.1), 0.0, np.sin(0.1), 0.0], np.float32)
    return usd_io.SplatFrames(
        positions=np.stack([base + [0.0, 0.01 * i, 0.0] for i in range(FRAMES)]).astype(np.float32),
        orientations=np.tile(quaternion, (FRAMES, count, 1)),
        scales=np.full((FRAMES, count, 3), 0.02, np.float32),
    )


def walk_motion(cylinder_rig) -> np.ndarray:
    """The body's own 10-frame animation, continued to FRAMES frames."""
    local = cylinder_rig["joint_local_transforms"]
    return np.concatenate([local, np.repeat(local[-1:], FRAMES - len(local), axis=0)])


@pytest.fixture(scope="module")
def shot(built_asset, grid_garment, cylinder_rig):
    points = garment_motion(grid_garment["rest_points"])
    splats = {"garment": splat_motion(20), "body": splat_motion(30)}
    cache, shot_path = usd_io.write_bake(
        built_asset["folder"] / "bake" / "walk", asset_path=built_asset["asset"], fps=FPS, garment_points=points,
        splats=splats, body_joint_local_transforms=walk_motion(cylinder_rig), start_time_code=START,
        provenance=dict(PROVENANCE, motion="walk"),
    )
    return dict(cache=cache, shot=shot_path, points=points, splats=splats)


def test_asset_composes_every_layer_and_validates(built_asset):
    assert_no_validation_errors(built_asset["asset"])
    stage = Usd.Stage.Open(str(built_asset["asset"]))
    layer_names = [Sdf.Layer.GetDisplayNameFromIdentifier(layer.identifier) for layer in stage.GetLayerStack(includeSessionLayers=False)]
    assert layer_names == ["asset.usda", "physics.usda", "gaussians.usdc", "garment.usdc", "body.usdc"]
    assert stage.GetRootLayer().subLayerPaths[0] == "./physics.usda"  # relative: the folder can move
    for path in (layout.BODY, layout.SKELETON, layout.BODY_MESH, layout.GARMENT, layout.BODY_SPLATS, layout.GARMENT_SPLATS):
        assert stage.GetPrimAtPath(path).IsDefined(), path


def test_a_users_overrides_layer_is_the_strongest_opinion(built_asset, tmp_path):
    overrides = tmp_path / "project" / "overrides" / "asset.usda"
    overrides.parent.mkdir(parents=True)
    layer = Sdf.Layer.CreateNew(str(overrides))
    garment = Sdf.CreatePrimInLayer(layer, layout.GARMENT)
    garment.specifier = Sdf.SpecifierOver
    Sdf.AttributeSpec(garment, "garmentPhysics:youngsModulus", Sdf.ValueTypeNames.Float).default = 7.5e5
    layer.Save()
    asset = usd_io.write_asset(
        tmp_path / "out" / "asset" / "asset.usda", body_path=built_asset["body"], garment_path=built_asset["garment"],
        physics_path=built_asset["physics"], overrides_path=overrides, fps=FPS, provenance=PROVENANCE)
    stage = Usd.Stage.Open(str(asset))
    assert stage.GetRootLayer().subLayerPaths[0] == "../../project/overrides/asset.usda"
    value = stage.GetPrimAtPath(layout.GARMENT).GetAttribute("garmentPhysics:youngsModulus").Get()
    assert value == pytest.approx(7.5e5)          # over physics.usda's fitted 3.5e5
    without = Usd.Stage.Open(str(built_asset["asset"]))
    assert without.GetPrimAtPath(layout.GARMENT).GetAttribute("garmentPhysics:youngsModulus").Get() == pytest.approx(3.5e5)


def test_every_layer_meets_stage_conventions(built_asset, shot):
    paths = [built_asset[k] for k in ("body", "garment", "gaussians", "physics", "asset")] + [shot["cache"], shot["shot"]]
    for path in paths:
        layer = Sdf.Layer.FindOrOpen(str(path))
        assert layer.pseudoRoot.GetInfo("upAxis") == "Y", path
        assert layer.pseudoRoot.GetInfo("metersPerUnit") == 1.0, path
        assert layer.defaultPrim == layout.ROOT_NAME, path
        assert layer.timeCodesPerSecond == FPS, path
        assert layer.customLayerData["avatarbake"]["stage"] == "test", path
    for path in (shot["cache"], shot["shot"]):
        layer = Sdf.Layer.FindOrOpen(str(path))
        assert (layer.startTimeCode, layer.endTimeCode) == (START, START + FRAMES - 1)


def test_each_written_layer_validates_alone(shot):
    assert_no_validation_errors(shot["cache"])
    assert_no_validation_errors(shot["shot"])


def test_shot_sublayers_cache_over_asset(shot, built_asset):
    layer = Sdf.Layer.FindOrOpen(str(shot["shot"]))
    assert list(layer.subLayerPaths) == ["./cache.usdc", "../../asset.usda"]
    cache_layer = Sdf.Layer.FindOrOpen(str(shot["cache"]))
    assert cache_layer.GetPrimAtPath(layout.GARMENT).specifier == Sdf.SpecifierOver
    stage = Usd.Stage.Open(str(shot["shot"]))
    # Topology, physics and splat colours come from the asset; motion from the cache.
    assert usd_io.read_garment_physics(stage)["youngsModulus"] == pytest.approx(3.5e5)
    assert len(UsdVol.ParticleField3DGaussianSplat(stage.GetPrimAtPath(layout.GARMENT_SPLATS)).GetRadianceSphericalHarmonicsCoefficientsAttr().Get()) == 20 * 4


def test_baked_samples_read_back_exactly(shot):
    stage = Usd.Stage.Open(str(shot["shot"]))
    baked = usd_io.read_baked_garment(stage)
    np.testing.assert_array_equal(baked.time_codes, START + np.arange(FRAMES))
    np.testing.assert_array_equal(baked.points, shot["points"])
    np.testing.assert_allclose(np.linalg.norm(baked.normals, axis=-1), 1.0, atol=1e-5)
    # Velocities are m/s finite differences of the points.
    np.testing.assert_allclose(baked.velocities[3], (shot["points"][4] - shot["points"][2]) * FPS / 2, atol=1e-5)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(layout.GARMENT))
    for frame in (0, 5, FRAMES - 1):
        low, high = np.asarray(mesh.GetExtentAttr().Get(START + frame))
        np.testing.assert_allclose(low, shot["points"][frame].min(axis=0))
        np.testing.assert_allclose(high, shot["points"][frame].max(axis=0))
    field = UsdVol.ParticleField3DGaussianSplat(stage.GetPrimAtPath(layout.GARMENT_SPLATS))
    for attribute, expected in ((field.GetPositionsAttr(), shot["splats"]["garment"].positions), (field.GetScalesAttr(), shot["splats"]["garment"].scales)):
        assert attribute.GetTimeSamples() == list(START + np.arange(FRAMES))
        np.testing.assert_array_equal(np.asarray(attribute.Get(START + 6)), expected[6])
    orientations = usd_io._vt.quatf_to_numpy(field.GetOrientationsAttr().Get(START + 2))
    np.testing.assert_array_equal(orientations, shot["splats"]["garment"].orientations[2])
    assert field.GetExtentAttr().GetNumTimeSamples() == FRAMES


def test_bake_with_new_body_motion(built_asset, grid_garment, cylinder_rig, tmp_path):
    """A new motion overrides the skeleton animation; UsdSkel skins the body to it and the
    skinned extent follows the new motion."""
    local = np.repeat(cylinder_rig["joint_local_transforms"][:1], FRAMES, axis=0).copy()
    for frame in range(FRAMES):
        local[frame, 1, :3, :3] = rotation_z(-0.08 * frame)
    cache, shot_path = usd_io.write_bake(
        built_asset["folder"] / "bake" / "spin", asset_path=built_asset["asset"], fps=FPS,
        garment_points=garment_motion(grid_garment["rest_points"]), body_joint_local_transforms=local,
        start_time_code=0.0, provenance=PROVENANCE,
    )
    assert_no_validation_errors(cache)
    assert_no_validation_errors(shot_path)
    stage = Usd.Stage.Open(str(shot_path))
    skel_cache = UsdSkel.Cache()
    skel_cache.Populate(UsdSkel.Root(stage.GetPrimAtPath(layout.BODY)), Usd.TraverseInstanceProxies())
    skel_query = skel_cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(layout.SKELETON)))
    skinning_query = skel_cache.GetSkinningQuery(stage.GetPrimAtPath(layout.BODY_MESH))
    world = world_from_local(local, cylinder_rig["parents"])
    frame = FRAMES - 1
    points = UsdGeom.Mesh(stage.GetPrimAtPath(layout.BODY_MESH)).GetPointsAttr().Get()
    skinning_query.ComputeSkinnedPoints(skel_query.ComputeSkinningTransforms(frame), points, frame)
    expected = linear_blend_skinning(cylinder_rig["rest_vertices"], cylinder_rig["skin_indices"], cylinder_rig["skin_weights"], world[frame], cylinder_rig["bind_transforms"])
    np.testing.assert_allclose(np.asarray(points), expected, atol=1e-5)
    low, high = np.asarray(UsdGeom.Boundable(stage.GetPrimAtPath(layout.BODY)).GetExtentAttr().Get(frame))
    np.testing.assert_allclose(low, expected.min(axis=0), atol=1e-5)
    np.testing.assert_allclose(high, expected.max(axis=0), atol=1e-5)
    assert usd_io.read_body(shot_path).joint_local_transforms.shape == (FRAMES, 3, 4, 4)


def test_bake_rejects_frame_count_mismatch(built_asset, grid_garment, tmp_path):
    points = garment_motion(grid_garment["rest_points"])
    with pytest.raises(usd_io.UsdInputError, match="frames"):
        usd_io.write_bake(tmp_path / "bad", asset_path=built_asset["asset"], fps=FPS, garment_points=points,
                          splats={"garment": usd_io.SplatFrames(*(a[:-1] for a in vars(splat_motion(20)).values()))})
    assert not (tmp_path / "bad" / "cache.usdc").exists()


def test_rewriting_a_layer_replaces_it_atomically(tmp_path, grid_garment):
    first = usd_io.write_garment(tmp_path / "garment.usdc", fps=FPS, physics={"density": 100.0}, **grid_garment)
    assert usd_io.read_garment_physics(first)["density"] == pytest.approx(100.0)
    usd_io.write_garment(tmp_path / "garment.usdc", fps=FPS, physics={"density": 200.0}, **grid_garment)
    assert usd_io.read_garment_physics(first)["density"] == pytest.approx(200.0)  # no stale cached layer
    assert sorted(p.name for p in tmp_path.iterdir()) == ["garment.usdc"]  # no temp files left


def test_bake_over_a_mesh_sequence_body(tmp_path, cylinder_rig, grid_garment):
    """Capture without a rig: the shot carries the motion's body points."""
    rest = cylinder_rig["rest_vertices"]
    body = usd_io.write_body_mesh_sequence(tmp_path / "body.usdc", vertices=np.stack([rest, rest + 0.01]), faces=cylinder_rig["faces"], fps=FPS)
    garment = usd_io.write_garment(tmp_path / "garment.usdc", fps=FPS, **grid_garment)
    asset = usd_io.write_asset(tmp_path / "asset.usda", body_path=body, garment_path=garment, fps=FPS)
    body_motion = np.stack([rest + [0.0, 0.0, 0.02 * i] for i in range(FRAMES)]).astype(np.float32)
    _, shot_path = usd_io.write_bake(
        tmp_path / "bake" / "m", asset_path=asset, fps=FPS, garment_points=garment_motion(grid_garment["rest_points"]),
        body_vertices=body_motion, provenance=PROVENANCE,
    )
    assert_no_validation_errors(shot_path)
    np.testing.assert_array_equal(usd_io.read_body(shot_path).vertices, body_motion)
