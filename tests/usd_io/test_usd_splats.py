"""gaussians.usdc: standard ParticleField3DGaussianSplat prims with binding primvars."""
from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdVol

import usd_io
from usd_io import layout
from usd_test_data import FPS, assert_no_validation_errors, random_splats


def test_gaussians_layer_validates_and_uses_the_standard_schema(built_asset):
    assert_no_validation_errors(built_asset["gaussians"])
    stage = Usd.Stage.Open(str(built_asset["gaussians"]))
    for path, degree in ((layout.BODY_SPLATS, 3), (layout.GARMENT_SPLATS, 1)):
        prim = stage.GetPrimAtPath(path)
        assert prim.IsA(UsdVol.ParticleField3DGaussianSplat)
        field = UsdVol.ParticleField3DGaussianSplat(prim)
        assert field.GetRadianceSphericalHarmonicsDegreeAttr().Get() == degree
        coefficients = field.GetRadianceSphericalHarmonicsCoefficientsAttr()
        assert coefficients.GetMetadata("elementSize") == (degree + 1) ** 2
        assert len(coefficients.Get()) == len(field.GetPositionsAttr().Get()) * (degree + 1) ** 2
        assert field.GetExtentAttr().HasAuthoredValue()
        assert prim.GetRelationship("binding:mesh").GetTargets() == [layout.SPLAT_PARENT_MESH[path.name.lower()]]
        assert UsdGeom.PrimvarsAPI(prim).GetPrimvar("binding:parentFaceIndex").GetInterpolation() == UsdGeom.Tokens.vertex


def test_read_gaussians_round_trip(built_asset, cylinder_rig, grid_garment):
    found = usd_io.read_gaussians(built_asset["asset"])
    assert set(found) == {"body", "garment"}
    expected = {
        "body": random_splats(30, 3, seed=1, faces=len(cylinder_rig["faces"])),
        "garment": random_splats(20, 1, seed=2, faces=len(grid_garment["faces"])),
    }
    for name, splats in found.items():
        want = expected[name]
        for field in ("positions", "scales", "opacities", "sh_coefficients", "parent_face_index", "local_offsets", "local_log_scales"):
            np.testing.assert_array_equal(getattr(splats, field), getattr(want, field), err_msg=field)
        np.testing.assert_allclose(splats.orientations, want.orientations, atol=1e-7)
        np.testing.assert_allclose(splats.local_rotations, want.local_rotations, atol=1e-7)


def test_extent_contains_every_gaussian_to_three_sigma(built_asset):
    stage = Usd.Stage.Open(str(built_asset["gaussians"]))
    for name, splats in usd_io.read_gaussians(stage).items():
        low, high = np.asarray(UsdVol.ParticleField3DGaussianSplat(stage.GetPrimAtPath(layout.SPLAT_PRIM[name])).GetExtentAttr().Get())
        reach = 3 * splats.scales.max(axis=1, keepdims=True)
        assert (splats.positions - reach >= low - 1e-6).all() and (splats.positions + reach <= high + 1e-6).all()


def test_splats_reject_log_space_values(tmp_path):
    splats = random_splats(5, 0, seed=4)
    splats.scales = np.log(splats.scales)  # log-space by mistake: negative
    with pytest.raises(usd_io.UsdInputError, match="linear"):
        usd_io.write_gaussians(tmp_path / "g.usdc", fps=FPS, garment=splats)
