"""body.usdc: UsdSkel rig and per-frame mesh body."""
from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdSkel

import usd_io
from usd_io import layout
from usd_test_data import FPS, PROVENANCE, assert_no_validation_errors, linear_blend_skinning, world_from_local


def test_rig_layer_conventions_and_validation(built_asset):
    body = built_asset["body"]
    assert_no_validation_errors(body)
    stage = Usd.Stage.Open(str(body))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == layout.ROOT
    assert stage.GetTimeCodesPerSecond() == FPS
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, 9.0)
    assert stage.GetRootLayer().customLayerData["avatarbake"]["key"] == PROVENANCE["key"]
    assert list(stage.GetRootLayer().customLayerData["avatarbake"]["params"]["frames"]) == [0, 9]


def test_rig_structure_is_standard_usdskel(built_asset, cylinder_rig):
    stage = Usd.Stage.Open(str(built_asset["body"]))
    assert stage.GetPrimAtPath(layout.BODY).IsA(UsdSkel.Root)
    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath(layout.SKELETON))
    assert list(skeleton.GetJointsAttr().Get()) == ["root", "root/spine", "root/spine/chest"]
    mesh = stage.GetPrimAtPath(layout.BODY_MESH)
    binding = UsdSkel.BindingAPI(mesh)
    assert mesh.HasAPI(UsdSkel.BindingAPI)
    assert binding.GetSkeletonRel().GetTargets() == [layout.SKELETON]
    assert binding.GetJointIndicesPrimvar().GetElementSize() == 2
    assert binding.GetJointWeightsPrimvar().GetElementSize() == 2
    assert binding.GetGeomBindTransformAttr().HasAuthoredValue()
    assert UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st").GetTypeName() == "texCoord2f[]"
    animation = UsdSkel.BindingAPI(skeleton.GetPrim()).GetAnimationSourceRel().GetTargets()
    assert animation == [layout.ANIMATION]


def test_usdskel_skinning_equals_reference_lbs(built_asset, cylinder_rig):
    """UsdSkel's own skinning of our layer = LBS of the input arrays in our documented
    (column-vector) matrix convention, at every frame: the convention is not transposed."""
    stage = Usd.Stage.Open(str(built_asset["body"]))
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath(layout.BODY))
    cache.Populate(root, Usd.TraverseInstanceProxies())
    skinning_query = cache.GetSkinningQuery(stage.GetPrimAtPath(layout.BODY_MESH))
    skel_query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(layout.SKELETON)))
    world = world_from_local(cylinder_rig["joint_local_transforms"], cylinder_rig["parents"])
    for frame in (0, 4, 9):
        time = Usd.TimeCode(frame)
        points = UsdGeom.Mesh(stage.GetPrimAtPath(layout.BODY_MESH)).GetPointsAttr().Get(time)
        skinning_query.ComputeSkinnedPoints(skel_query.ComputeSkinningTransforms(time), points, time)
        expected = linear_blend_skinning(
            cylinder_rig["rest_vertices"], cylinder_rig["skin_indices"], cylinder_rig["skin_weights"],
            world[frame], cylinder_rig["bind_transforms"],
        )
        np.testing.assert_allclose(np.asarray(points), expected, atol=1e-5)
    # Motion happens (so the comparison above is not trivially at rest).
    assert np.abs(expected - cylinder_rig["rest_vertices"]).max() > 0.05


def test_skinned_extents_cover_skinned_points(built_asset, cylinder_rig):
    stage = Usd.Stage.Open(str(built_asset["body"]))
    extent_attr = UsdGeom.Boundable(stage.GetPrimAtPath(layout.BODY)).GetExtentAttr()
    world = world_from_local(cylinder_rig["joint_local_transforms"], cylinder_rig["parents"])
    assert extent_attr.GetTimeSamples() == list(range(10))
    for frame in range(10):
        skinned = linear_blend_skinning(
            cylinder_rig["rest_vertices"], cylinder_rig["skin_indices"], cylinder_rig["skin_weights"],
            world[frame], cylinder_rig["bind_transforms"],
        )
        low, high = np.asarray(extent_attr.Get(frame))
        assert (skinned >= low - 1e-5).all() and (skinned <= high + 1e-5).all()


def test_read_body_rig_round_trip(built_asset, cylinder_rig):
    rig = usd_io.read_body(built_asset["asset"])  # through the composed asset
    assert rig.is_skinned
    np.testing.assert_array_equal(rig.rest_vertices, cylinder_rig["rest_vertices"])
    np.testing.assert_array_equal(rig.faces, cylinder_rig["faces"])
    np.testing.assert_array_equal(rig.uv, cylinder_rig["uv"])
    assert rig.joint_names == cylinder_rig["joint_names"]
    np.testing.assert_array_equal(rig.parents, cylinder_rig["parents"])
    np.testing.assert_allclose(rig.bind_transforms, cylinder_rig["bind_transforms"], atol=1e-12)
    np.testing.assert_array_equal(rig.skin_indices, cylinder_rig["skin_indices"])
    np.testing.assert_allclose(rig.skin_weights, cylinder_rig["skin_weights"], atol=1e-7)
    np.testing.assert_allclose(rig.joint_local_transforms, cylinder_rig["joint_local_transforms"], atol=1e-6)
    np.testing.assert_array_equal(rig.time_codes, np.arange(10.0))
    assert rig.fps == FPS


def test_mesh_sequence_body(tmp_path, cylinder_rig):
    frames = np.stack([cylinder_rig["rest_vertices"] + [0.0, 0.01 * i, 0.0] for i in range(5)])
    path = usd_io.write_body_mesh_sequence(
        tmp_path / "body.usdc", vertices=frames, faces=cylinder_rig["faces"], uv=cylinder_rig["uv"], fps=30.0,
        provenance=PROVENANCE, start_time_code=100,
    )
    assert_no_validation_errors(path)
    stage = Usd.Stage.Open(str(path))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (100.0, 104.0)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(layout.BODY_MESH))
    assert mesh.GetPointsAttr().GetTimeSamples() == [100.0, 101.0, 102.0, 103.0, 104.0]
    assert mesh.GetExtentAttr().GetTimeSamples() == mesh.GetPointsAttr().GetTimeSamples()
    body = usd_io.read_body(path)
    assert not body.is_skinned
    np.testing.assert_array_equal(body.vertices, frames.astype(np.float32))


def test_rig_rejects_bad_input(tmp_path, cylinder_rig):
    bad_parents = dict(cylinder_rig, parents=np.array([-1, 2, 0]))
    with pytest.raises(usd_io.UsdInputError, match="parent"):
        usd_io.write_body_rig(tmp_path / "a.usdc", fps=FPS, **bad_parents)
    nan_vertices = cylinder_rig["rest_vertices"].copy()
    nan_vertices[3, 1] = np.nan
    with pytest.raises(usd_io.UsdInputError, match="NaN"):
        usd_io.write_body_rig(tmp_path / "b.usdc", fps=FPS, **dict(cylinder_rig, rest_vertices=nan_vertices))
    with pytest.raises(usd_io.UsdInputError, match="skin_weights"):
        usd_io.write_body_rig(tmp_path / "c.usdc", fps=FPS, **dict(cylinder_rig, skin_weights=cylinder_rig["skin_weights"][:, :1]))
    assert not list(tmp_path.iterdir()), "a failed write must leave nothing behind"
