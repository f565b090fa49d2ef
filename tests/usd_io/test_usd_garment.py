"""garment.usdc and physics.usda: mesh, rest shape, attachment subset, physics schema and
material, fitted values layered on top, a user's edit winning over both."""
from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdPhysics, UsdShade

import usd_io
from usd_io import layout
from usd_test_data import FPS, PROVENANCE, assert_no_validation_errors


def test_garment_layer_validates_and_is_structured(built_asset, grid_garment):
    assert_no_validation_errors(built_asset["garment"])
    stage = Usd.Stage.Open(str(built_asset["garment"]))
    assert stage.GetDefaultPrim().GetPath() == layout.ROOT
    prim = stage.GetPrimAtPath(layout.GARMENT)
    assert prim.IsA(UsdGeom.Mesh) and prim.HasAPI(usd_io.GARMENT_PHYSICS_API)
    mesh = UsdGeom.Mesh(prim)
    assert mesh.GetNormalsInterpolation() == UsdGeom.Tokens.vertex
    normals = np.asarray(mesh.GetNormalsAttr().Get())
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    assert UsdGeom.PrimvarsAPI(prim).GetPrimvar("st").GetTypeName() == "texCoord2f[]"
    rest = UsdGeom.PrimvarsAPI(prim).GetPrimvar("restPoints")
    assert rest.GetInterpolation() == UsdGeom.Tokens.vertex
    subsets = UsdGeom.Subset.GetGeomSubsets(mesh, UsdGeom.Tokens.point, "attachment")
    assert len(subsets) == 1
    assert list(subsets[0].GetIndicesAttr().Get()) == list(grid_garment["attachment_vertex_ids"])
    # UsdPhysics material bound for the physics purpose.
    material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial("physics")
    assert material and material.GetPrim().HasAPI(UsdPhysics.MaterialAPI)
    assert UsdPhysics.MaterialAPI(material.GetPrim()).GetDensityAttr().Get() == pytest.approx(300.0)
    assert prim.GetAttribute("garmentPhysics:youngsModulus").Get() == pytest.approx(2.0e5)


def test_physics_overlay_is_an_over_that_validates(built_asset):
    assert_no_validation_errors(built_asset["physics"])
    layer = Sdf.Layer.FindOrOpen(str(built_asset["physics"]))
    garment_spec = layer.GetPrimAtPath(layout.GARMENT)
    assert garment_spec.specifier == Sdf.SpecifierOver
    assert layer.GetPrimAtPath(layout.ROOT).specifier == Sdf.SpecifierOver
    assert garment_spec.attributes["garmentPhysics:youngsModulus"].default == pytest.approx(3.5e5)


def test_read_garment_composes_fitted_values(built_asset, grid_garment):
    garment = usd_io.read_garment(built_asset["asset"])
    np.testing.assert_array_equal(garment.rest_points, grid_garment["rest_points"])
    np.testing.assert_array_equal(garment.points, grid_garment["rest_points"])
    np.testing.assert_array_equal(garment.faces, grid_garment["faces"])
    np.testing.assert_array_equal(garment.uv, grid_garment["uv"])
    np.testing.assert_array_equal(garment.attachment_vertex_ids, grid_garment["attachment_vertex_ids"])
    np.testing.assert_array_equal(garment.attachment_body_face_ids, grid_garment["attachment_body_face_ids"])
    np.testing.assert_array_equal(garment.attachment_barycentrics, grid_garment["attachment_barycentrics"])
    # physics.usda beats garment.usdc; unfitted values keep garment.usdc's or the fallback.
    assert garment.physics["youngsModulus"] == pytest.approx(3.5e5)
    assert garment.physics["density"] == pytest.approx(250.0)
    assert garment.physics["restShapeAlpha"] == pytest.approx(0.97)
    assert garment.physics["frictionAngle"] == pytest.approx(40.0)
    assert garment.body_friction == pytest.approx(0.4)
    # garment.usdc alone still has its own default values.
    assert usd_io.read_garment_physics(built_asset["garment"])["youngsModulus"] == pytest.approx(2.0e5)


def test_user_edit_in_asset_wins(built_asset, tmp_path):
    """A DCC user edits a value in (a copy of) asset.usda: the strongest layer wins."""
    import shutil

    folder = tmp_path / "asset"
    shutil.copytree(built_asset["folder"], folder)
    stage = Usd.Stage.Open(str(folder / "asset.usda"))
    stage.GetPrimAtPath(layout.GARMENT).GetAttribute("garmentPhysics:thickness").Set(0.0025)
    stage.Save()
    assert usd_io.read_garment_physics(folder / "asset.usda")["thickness"] == pytest.approx(0.0025)
    assert usd_io.read_garment_physics(folder / "asset.usda")["youngsModulus"] == pytest.approx(3.5e5)
    assert_no_validation_errors(folder / "asset.usda")


def test_garment_with_captured_points_and_snake_case_physics(tmp_path, grid_garment):
    captured = grid_garment["rest_points"] + np.array([0.0, -0.01, 0.0], np.float32)
    path = usd_io.write_garment(
        tmp_path / "garment.usdc", fps=FPS, provenance=PROVENANCE, points=captured,
        physics={"youngs_modulus": 1.5e5, "rest_shape_alpha": 1.02}, **grid_garment,
    )
    garment = usd_io.read_garment(path)
    np.testing.assert_array_equal(garment.points, captured)
    np.testing.assert_array_equal(garment.rest_points, grid_garment["rest_points"])
    assert garment.physics["restShapeAlpha"] == pytest.approx(1.02)


def test_garment_rejects_bad_input(tmp_path, grid_garment):
    with pytest.raises(usd_io.UsdInputError, match="unknown garment physics"):
        usd_io.write_garment(tmp_path / "g.usdc", fps=FPS, physics={"stiffness": 1.0}, **grid_garment)
    with pytest.raises(usd_io.UsdInputError, match="differ in length"):
        usd_io.write_garment(tmp_path / "g.usdc", fps=FPS, **dict(grid_garment, attachment_body_face_ids=[1, 2]))
    with pytest.raises(usd_io.UsdInputError, match="out of range"):
        usd_io.write_garment(tmp_path / "g.usdc", fps=FPS, **dict(grid_garment, faces=grid_garment["faces"] + 100))
    assert not list(tmp_path.iterdir())
